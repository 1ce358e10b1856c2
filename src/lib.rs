//! sparsevol: renders large, sparse scalar volumes fast.
//!
//! The CPU side ([`core`]) covers the cells a colormap makes visible with few
//! axis-aligned bricks, packs them into one 3D atlas and cuts view-aligned slice
//! polygons in back-to-front order. The GPU side ([`gpu`]) uploads the atlas and
//! composites the slices with hand-written Vulkan; [`gpu`] can run on its own
//! instance/device or inside a host engine's.

#![warn(unsafe_op_in_unsafe_fn)]

pub mod core;
pub mod gpu;
pub mod headless;
#[cfg(feature = "viewer")]
pub mod viewer;

/// The Vulkan bindings our GPU API is expressed in.
pub use ash;
/// The allocator our GPU API shares with a host.
pub use gpu_allocator;
