//! Device memory through gpu-allocator: every allocation named, freed before its handle
//! is destroyed.

use ash::vk;
use gpu_allocator::MemoryLocation;
use gpu_allocator::vulkan::{Allocation, AllocationCreateDesc, AllocationScheme};

use super::context::Context;
use super::error::{Error, Result};

/// Allocates memory for `requirements` under `name`.
pub fn allocate(
    ctx: &Context,
    name: &str,
    requirements: vk::MemoryRequirements,
    location: MemoryLocation,
    linear: bool,
) -> Result<Allocation> {
    ctx.allocator()
        .allocate(&AllocationCreateDesc {
            name,
            requirements,
            location,
            linear,
            allocation_scheme: AllocationScheme::GpuAllocatorManaged,
        })
        .map_err(|e| Error::allocation(name, e))
}

/// Returns `allocation` to the allocator. A failure here is a bug in the allocator's
/// bookkeeping; it is reported in the validation log rather than aborting teardown.
pub fn free(ctx: &Context, allocation: Allocation) {
    if let Err(e) = ctx.allocator().free(allocation) {
        ctx.validation_log()
            .push(format!("[memory] gpu-allocator free failed: {e}"));
    }
}
