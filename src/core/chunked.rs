//! Chunked sample sources: volumes read a chunk at a time (OME-Zarr arrays, generators),
//! never held whole.
//!
//! A [`ChunkSource`] is what the chunk min/max index and the lazy loader consume; the
//! OME-Zarr reader and the built-in generators implement it. Chunks tile the sample grid
//! from the origin; those on the far faces are clipped to the volume.

use super::error::Result;
use super::volume::{VoxelData, VoxelType};

/// A volume whose samples are read chunk by chunk.
pub trait ChunkSource: Send + Sync {
    /// Samples per axis (x, y, z).
    fn dims(&self) -> [usize; 3];

    /// Samples per chunk and axis (x, y, z); edge chunks are clipped to [`Self::dims`].
    fn chunk_shape(&self) -> [usize; 3];

    /// The storage type of the samples (as [`Self::read_chunk`] returns them).
    fn voxel_type(&self) -> VoxelType;

    /// Sample index → world (SPEC §13), as [`crate::core::Volume::world_from_voxel`].
    fn world_from_voxel(&self) -> glam::DMat4;

    /// A stable key for caches: changes whenever the samples may have changed (for a
    /// file store: path, metadata, size and modification time).
    fn identity(&self) -> String;

    /// What to call the source in messages (a path, a URL, a generator name).
    fn describe(&self) -> String;

    /// Number of chunks per axis.
    fn chunk_grid(&self) -> [usize; 3] {
        let (d, c) = (self.dims(), self.chunk_shape());
        std::array::from_fn(|a| d[a].div_ceil(c[a].max(1)))
    }

    /// The sample box of chunk `chunk` (chunk coordinates): (first sample, extent),
    /// clipped to the volume.
    fn chunk_box(&self, chunk: [usize; 3]) -> ([usize; 3], [usize; 3]) {
        let (d, c) = (self.dims(), self.chunk_shape());
        let lo: [usize; 3] = std::array::from_fn(|a| chunk[a] * c[a]);
        (lo, std::array::from_fn(|a| c[a].min(d[a].saturating_sub(lo[a]))))
    }

    /// Reads chunk `chunk` (chunk coordinates): the samples of [`Self::chunk_box`], x
    /// fastest, in [`Self::voxel_type`]. Errors name the chunk and the source.
    fn read_chunk(&self, chunk: [usize; 3]) -> Result<VoxelData>;
}
