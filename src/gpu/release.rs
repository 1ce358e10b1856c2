//! Deferred release: an object replaced while submissions that use it may still run on
//! the device (an atlas recreated, a colormap resized, a descriptor pool rewritten, a
//! vertex buffer grown) is parked with the timeline value of the last submission that
//! could use it, and destroyed only once the timeline has passed that value.

use ash::vk;

use super::buffer::Buffer;
use super::context::Context;
use super::image::Image;

/// Something waiting for the device.
pub enum Garbage {
    Image(Image),
    Buffer(Buffer),
    DescriptorPool(vk::DescriptorPool),
}

impl Garbage {
    fn destroy(self, ctx: &Context) {
        match self {
            Garbage::Image(i) => i.destroy(ctx),
            Garbage::Buffer(b) => b.destroy(ctx),
            // SAFETY: ours; the timeline passed every submission that used its sets.
            Garbage::DescriptorPool(p) => unsafe { ctx.device().destroy_descriptor_pool(p, None) },
        }
    }
}

/// Parked objects, each with the timeline value after which it is unused.
#[derive(Default)]
pub struct DeferredRelease {
    items: Vec<(u64, Garbage)>,
}

impl DeferredRelease {
    /// Parks `g` until the timeline reaches `after`.
    pub fn push(&mut self, after: u64, g: Garbage) {
        self.items.push((after, g));
    }

    /// Objects still parked.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// True when nothing is parked.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Destroys what the timeline (now at `completed`) has passed.
    pub fn collect(&mut self, ctx: &Context, completed: u64) {
        let (done, keep): (Vec<_>, Vec<_>) = std::mem::take(&mut self.items)
            .into_iter()
            .partition(|(t, _)| *t <= completed);
        self.items = keep;
        for (_, g) in done {
            g.destroy(ctx);
        }
    }

    /// Destroys everything (reverse order of parking). The device must be idle.
    pub fn destroy(self, ctx: &Context) {
        for (_, g) in self.items.into_iter().rev() {
            g.destroy(ctx);
        }
    }
}
