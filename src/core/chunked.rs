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
        (
            lo,
            std::array::from_fn(|a| c[a].min(d[a].saturating_sub(lo[a]))),
        )
    }

    /// Reads chunk `chunk` (chunk coordinates): the samples of [`Self::chunk_box`], x
    /// fastest, in [`Self::voxel_type`]. Errors name the chunk and the source.
    fn read_chunk(&self, chunk: [usize; 3]) -> Result<VoxelData>;
}

/// An in-memory [`Volume`](super::Volume) seen as a [`ChunkSource`] with a chosen chunk
/// shape: what writers that stream chunk by chunk take for a loaded volume, and what
/// tests compare chunked paths against.
pub struct VolumeChunks<'a> {
    volume: &'a super::Volume,
    chunk: [usize; 3],
    name: String,
}

impl<'a> VolumeChunks<'a> {
    /// `volume` cut into chunks of `chunk` samples (each axis ≥ 1); `name` is used in
    /// messages and as the cache identity.
    pub fn new(volume: &'a super::Volume, chunk: [usize; 3], name: impl Into<String>) -> Self {
        VolumeChunks {
            volume,
            chunk: chunk.map(|c| c.max(1)),
            name: name.into(),
        }
    }
}

impl ChunkSource for VolumeChunks<'_> {
    fn dims(&self) -> [usize; 3] {
        self.volume.dims()
    }

    fn chunk_shape(&self) -> [usize; 3] {
        self.chunk
    }

    fn voxel_type(&self) -> VoxelType {
        self.volume.voxel_type()
    }

    fn world_from_voxel(&self) -> glam::DMat4 {
        self.volume.world_from_voxel()
    }

    fn identity(&self) -> String {
        format!("memory:{}", self.name)
    }

    fn describe(&self) -> String {
        self.name.clone()
    }

    fn read_chunk(&self, chunk: [usize; 3]) -> Result<VoxelData> {
        let grid = self.chunk_grid();
        if (0..3).any(|a| chunk[a] >= grid[a]) {
            return Err(super::Error::invalid(
                "chunk",
                format!(
                    "chunk {chunk:?} of {} is outside its chunk grid {grid:?}",
                    self.name
                ),
            ));
        }
        let (lo, size) = self.chunk_box(chunk);
        let v = self.volume;
        let index = |x: usize, y: usize, z: usize| v.index(lo[0] + x, lo[1] + y, lo[2] + z);
        // Row by row: x runs are contiguous in the volume.
        fn gather<T: Copy>(
            src: &[T],
            size: [usize; 3],
            index: impl Fn(usize, usize, usize) -> usize,
        ) -> Vec<T> {
            let mut out = Vec::with_capacity(size[0] * size[1] * size[2]);
            for z in 0..size[2] {
                for y in 0..size[1] {
                    let start = index(0, y, z);
                    out.extend_from_slice(&src[start..start + size[0]]);
                }
            }
            out
        }
        if v.resident().is_some() {
            // A chunk-backed volume has no flat sample array: read sample by sample.
            let n = size.iter().product::<usize>();
            let mut out = Vec::with_capacity(n);
            for z in 0..size[2] {
                for y in 0..size[1] {
                    for x in 0..size[0] {
                        out.push(v.value(lo[0] + x, lo[1] + y, lo[2] + z));
                    }
                }
            }
            return Ok(match v.voxel_type() {
                VoxelType::U8 => VoxelData::U8(out.into_iter().map(|x| x as u8).collect()),
                VoxelType::U16 => VoxelData::U16(out.into_iter().map(|x| x as u16).collect()),
                VoxelType::F32 => VoxelData::F32(out),
            });
        }
        Ok(match v.data() {
            VoxelData::U8(s) => VoxelData::U8(gather(s, size, index)),
            VoxelData::U16(s) => VoxelData::U16(gather(s, size, index)),
            VoxelData::F32(s) => VoxelData::F32(gather(s, size, index)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::Volume;

    #[test]
    fn volume_chunks_tile_the_volume_exactly() {
        let dims = [5, 4, 3];
        let data: Vec<u16> = (0..60).collect();
        let v = Volume::new(dims, [1.0; 3], VoxelData::U16(data)).unwrap();
        let src = VolumeChunks::new(&v, [2, 3, 2], "t");
        assert_eq!(src.chunk_grid(), [3, 2, 2]);
        let mut seen = vec![0u32; 60];
        for cz in 0..2 {
            for cy in 0..2 {
                for cx in 0..3 {
                    let (lo, size) = src.chunk_box([cx, cy, cz]);
                    let VoxelData::U16(c) = src.read_chunk([cx, cy, cz]).unwrap() else {
                        panic!("type changed");
                    };
                    assert_eq!(c.len(), size.iter().product::<usize>());
                    let mut n = 0;
                    for z in 0..size[2] {
                        for y in 0..size[1] {
                            for x in 0..size[0] {
                                let i = v.index(lo[0] + x, lo[1] + y, lo[2] + z);
                                assert_eq!(c[n] as usize, i);
                                seen[i] += 1;
                                n += 1;
                            }
                        }
                    }
                }
            }
        }
        assert!(
            seen.iter().all(|&s| s == 1),
            "every sample in exactly one chunk"
        );
        assert!(src.read_chunk([3, 0, 0]).is_err());
    }
}
