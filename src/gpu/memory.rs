//! Device memory through gpu-allocator: every allocation named, freed before its handle
//! is destroyed; [`report`] sums the live allocations by category from those names.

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

/// Live device bytes by category, from gpu-allocator's report (allocation names).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct MemoryReport {
    /// Atlas images (`atlas N`).
    pub atlas: u64,
    /// The colormap image.
    pub colormap: u64,
    /// The staging ring (`upload staging N`).
    pub staging: u64,
    /// Per-frame vertex buffers (`slice vertices N`).
    pub vertex: u64,
    /// Render target and readback (`offscreen …`), and a MIP/minIP value target.
    pub target: u64,
    /// Anything else (a host's allocations in a shared allocator, readback of tools).
    pub other: u64,
    /// All live allocations.
    pub total: u64,
}

/// Sums the allocator's live allocations by category.
pub fn report(ctx: &Context) -> MemoryReport {
    let r = ctx.allocator().generate_report();
    let mut m = MemoryReport {
        total: r.total_allocated_bytes,
        ..Default::default()
    };
    for a in &r.allocations {
        let n = a.name.as_str();
        let slot = if n.starts_with("atlas ") && !n.contains("readback") {
            &mut m.atlas
        } else if n == "colormap" {
            &mut m.colormap
        } else if n.starts_with("upload staging") {
            &mut m.staging
        } else if n.starts_with("slice vertices") {
            &mut m.vertex
        } else if n.starts_with("offscreen") || n.starts_with("projection value") {
            &mut m.target
        } else {
            &mut m.other
        };
        *slot += a.size;
    }
    m
}
