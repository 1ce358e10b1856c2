//! The Vulkan-free core: volumes, colormaps, the min/max pyramid, relevance, bricking,
//! atlas packing, visibility order, slicing and the software ray caster.
//!
//! Nothing here imports `ash`; a test keeps it that way.

pub mod blend;
pub mod brick;
pub mod budget;
pub mod camera;
pub mod channels;
pub mod chunked;
pub mod chunkindex;
pub mod datasets;
pub mod error;
pub mod frame;
pub mod io;
pub mod lazy;
pub mod metrics;
pub mod output;
pub mod pack;
pub mod raycast;
pub mod shade;
pub mod slice;
pub mod sparsegen;
pub mod transfer;
pub mod volume;
pub mod world;

pub use blend::Blend;
pub use brick::{Brick, BrickTree, CellBox, Node};
pub use camera::{Camera, Orbit, ViewFrame};
pub use error::{Error, Result};
pub use pack::{AtlasLayout, PackOptions, Placement};
pub use slice::{DrawRange, SliceGeometry, SliceVertex};
pub use transfer::{ControlPoint, Interpolation, TransferFunction};
pub use volume::{Volume, VoxelData, VoxelType};
pub mod amr;
pub mod anatomy;
pub mod bricking;
pub mod cost;
pub mod full;
pub mod octree;
pub mod pyramid;
pub mod relevance;
pub mod resident;
#[cfg(test)]
pub(crate) mod test_rng;
