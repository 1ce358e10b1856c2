//! The renderer's timeline semaphore. Every submission that carries renderer commands
//! signals the next value ([`Timeline::advance`]); staging chunks, frame slots and
//! deferred releases are tagged with the value of the submission that uses them, and
//! are reused or destroyed once [`Timeline::completed`] has passed it.

use ash::vk;

use super::context::Context;
use super::error::{Result, VkResultExt};

/// Longest wait for the device before giving up (60 s).
const WAIT_TIMEOUT_NS: u64 = 60_000_000_000;

/// A timeline semaphore and the value the next submission signals.
pub struct Timeline {
    raw: vk::Semaphore,
    next: u64,
}

impl Timeline {
    /// A timeline at 0; the first submission signals 1.
    pub fn create(ctx: &Context, name: &str) -> Result<Timeline> {
        let mut ty = vk::SemaphoreTypeCreateInfo::default()
            .semaphore_type(vk::SemaphoreType::TIMELINE)
            .initial_value(0);
        let info = vk::SemaphoreCreateInfo::default().push_next(&mut ty);
        // SAFETY: valid device (timelineSemaphore enabled) and create info.
        let raw = unsafe { ctx.device().create_semaphore(&info, None) }.vk("vkCreateSemaphore")?;
        ctx.name(raw, name);
        Ok(Timeline { raw, next: 1 })
    }

    /// The semaphore (for the host's submit).
    pub fn raw(&self) -> vk::Semaphore {
        self.raw
    }

    /// The value the next submission signals (what is recorded now is tagged with it).
    pub fn pending(&self) -> u64 {
        self.next
    }

    /// Returns the pending value and moves on to the next one.
    pub fn advance(&mut self) -> u64 {
        self.next += 1;
        self.next - 1
    }

    /// The value the device has reached.
    pub fn completed(&self, ctx: &Context) -> Result<u64> {
        // SAFETY: our semaphore on this device.
        unsafe { ctx.device().get_semaphore_counter_value(self.raw) }
            .vk("vkGetSemaphoreCounterValue")
    }

    /// Blocks until the device reaches `value` (returns at once for values never
    /// handed out, which no submission will signal).
    pub fn wait(&self, ctx: &Context, value: u64) -> Result<()> {
        if value == 0 || value >= self.next {
            return Ok(());
        }
        let sems = [self.raw];
        let values = [value];
        let info = vk::SemaphoreWaitInfo::default()
            .semaphores(&sems)
            .values(&values);
        // SAFETY: our semaphore; `value` was handed out to a submission. A bounded wait:
        // a host that never submitted the value gets an error, not a hang.
        unsafe { ctx.device().wait_semaphores(&info, WAIT_TIMEOUT_NS) }.vk("vkWaitSemaphores")
    }

    /// Destroys the semaphore. No pending submission may signal it.
    pub fn destroy(self, ctx: &Context) {
        // SAFETY: ours; the caller guarantees it is unused.
        unsafe { ctx.device().destroy_semaphore(self.raw, None) };
    }
}
