//! Buffers: a [`BufferDesc`], the [`Buffer`] holding handle and allocation, one create
//! function, explicit [`Buffer::destroy`].

use ash::vk;
use gpu_allocator::MemoryLocation;
use gpu_allocator::vulkan::Allocation;

use super::context::Context;
use super::error::{Error, Result, VkResultExt};
use super::memory;

/// What buffer to create.
#[derive(Clone, Debug)]
pub struct BufferDesc<'a> {
    pub name: &'a str,
    pub size: u64,
    pub usage: vk::BufferUsageFlags,
    /// `CpuToGpu` for staging and vertex data, `GpuToCpu` for readback.
    pub location: MemoryLocation,
}

/// A buffer bound to its own allocation.
#[derive(Debug)]
pub struct Buffer {
    pub raw: vk::Buffer,
    pub size: u64,
    allocation: Option<Allocation>,
}

impl Buffer {
    /// Creates the buffer, allocates its memory (named after the buffer) and binds it;
    /// a failure undoes what was made.
    pub fn create(ctx: &Context, desc: &BufferDesc<'_>) -> Result<Buffer> {
        if desc.size == 0 {
            return Err(Error::invalid(desc.name, "buffer size 0"));
        }
        let info = vk::BufferCreateInfo::default()
            .size(desc.size)
            .usage(desc.usage)
            .sharing_mode(vk::SharingMode::EXCLUSIVE);
        // SAFETY: valid device and create info.
        let raw = unsafe { ctx.device().create_buffer(&info, None) }.vk("vkCreateBuffer")?;
        // SAFETY: `raw` was just created on this device.
        let requirements = unsafe { ctx.device().get_buffer_memory_requirements(raw) };
        let allocation = match memory::allocate(ctx, desc.name, requirements, desc.location, true) {
            Ok(a) => a,
            Err(e) => {
                // SAFETY: unused, just created.
                unsafe { ctx.device().destroy_buffer(raw, None) };
                return Err(e);
            }
        };
        // SAFETY: the allocation satisfies `requirements` and is bound once.
        let bound = unsafe {
            ctx.device()
                .bind_buffer_memory(raw, allocation.memory(), allocation.offset())
        }
        .vk("vkBindBufferMemory");
        if let Err(e) = bound {
            memory::free(ctx, allocation);
            // SAFETY: unused, just created.
            unsafe { ctx.device().destroy_buffer(raw, None) };
            return Err(e);
        }
        ctx.name(raw, desc.name);
        Ok(Buffer {
            raw,
            size: desc.size,
            allocation: Some(allocation),
        })
    }

    /// The mapped bytes of a host-visible buffer.
    pub fn mapped_mut(&mut self) -> Result<&mut [u8]> {
        self.allocation
            .as_mut()
            .and_then(|a| a.mapped_slice_mut())
            .ok_or_else(|| Error::invalid("buffer", "not host-visible"))
    }

    /// The mapped bytes of a host-visible buffer.
    pub fn mapped(&self) -> Result<&[u8]> {
        self.allocation
            .as_ref()
            .and_then(|a| a.mapped_slice())
            .ok_or_else(|| Error::invalid("buffer", "not host-visible"))
    }

    /// Frees the memory, then destroys the buffer. The GPU must be done with it.
    pub fn destroy(mut self, ctx: &Context) {
        if let Some(a) = self.allocation.take() {
            memory::free(ctx, a);
        }
        // SAFETY: created by us on this device; the caller guarantees it is unused.
        unsafe { ctx.device().destroy_buffer(self.raw, None) };
    }
}

impl Drop for Buffer {
    /// Only warns: destruction needs the context, so it is explicit (`destroy`).
    fn drop(&mut self) {
        if let Some(a) = &self.allocation {
            eprintln!(
                "sparsevol: buffer {:?} dropped without destroy(); its memory ({} bytes) leaks",
                self.raw,
                a.size()
            );
        }
    }
}
