//! `sparse-tubes`: a built-in sparse u16 data set generated chunk by chunk, so that it
//! can be as large as the disk (not the memory) allows: random straight tubes (bright
//! cores with a soft rim) in a black volume, about 0.2 % bright voxels at every scale.
//!
//! Each chunk is generated from the tubes whose bounding box (grown by the rim) meets
//! it, so generating a chunk costs its samples times the few tubes near it, and any
//! chunk can be generated alone, in any order: a [`ChunkSource`].

use super::chunked::ChunkSource;
use super::error::{Error, Result};
use super::transfer::{ControlPoint, TransferFunction};
use super::volume::{VoxelData, VoxelType, validate_dims};

/// The data set's name.
pub const NAME: &str = "sparse-tubes";

/// Samples per axis at scale 1.
pub const BASE_DIMS: usize = 512;

/// Tubes at every scale (they grow with it, so the bright fraction stays put). Thick
/// and few rather than thin and many: 0.2 % bright voxels then fill a small share of
/// the 64³ chunks, as clustered structures in real sparse stacks do.
const TUBES: usize = 36;

/// Value of a tube's centre line; the core stays above [`BRIGHT`].
const PEAK: f32 = 40000.0;

/// Samples at or above this are "bright".
pub const BRIGHT: u16 = 20000;

/// Samples per chunk and axis (the OME-Zarr writer's default).
pub const CHUNK: usize = 64;

/// One tube: a segment with a radius, in samples.
#[derive(Clone, Copy, Debug)]
struct Tube {
    a: [f32; 3],
    b: [f32; 3],
    radius: f32,
    /// Samples beyond the radius over which the value falls to 0.
    rim: f32,
}

impl Tube {
    /// Box of samples the tube can touch: `lo ..= hi`.
    fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        let r = self.radius + self.rim;
        (
            std::array::from_fn(|i| self.a[i].min(self.b[i]) - r),
            std::array::from_fn(|i| self.a[i].max(self.b[i]) + r),
        )
    }

    /// The value at `p`: `PEAK` on the axis, `BRIGHT` at the radius, 0 past the rim.
    #[inline]
    fn value(&self, p: [f32; 3]) -> f32 {
        let ab: [f32; 3] = std::array::from_fn(|i| self.b[i] - self.a[i]);
        let ap: [f32; 3] = std::array::from_fn(|i| p[i] - self.a[i]);
        let len2: f32 = ab.iter().map(|x| x * x).sum();
        let t = if len2 > 0.0 {
            ((0..3).map(|i| ab[i] * ap[i]).sum::<f32>() / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d2: f32 = (0..3).map(|i| (ap[i] - t * ab[i]).powi(2)).sum();
        let d = d2.sqrt();
        if d <= self.radius {
            PEAK - (PEAK - BRIGHT as f32) * d / self.radius
        } else if d < self.radius + self.rim {
            BRIGHT as f32 * 0.5 * (1.0 - (d - self.radius) / self.rim)
        } else {
            0.0
        }
    }
}

/// The `sparse-tubes` data set at an integer-free `scale` (≥ 1/16): `512·scale` samples
/// per axis, u16, spacing 1, 64³ chunks.
pub struct SparseTubes {
    dims: [usize; 3],
    scale: f32,
    seed: u64,
    tubes: Vec<Tube>,
}

impl SparseTubes {
    /// The data set at `scale` (`512·scale` samples per axis, 1/16 ≤ scale ≤ 8) from
    /// `seed`.
    pub fn new(scale: f32, seed: u64) -> Result<Self> {
        if !(scale.is_finite() && (1.0 / 16.0..=8.0).contains(&scale)) {
            return Err(Error::invalid(
                "scale",
                format!("{scale} for {NAME}; it takes 1/16 ..= 8 (512·scale samples per axis)"),
            ));
        }
        let n = ((BASE_DIMS as f64 * scale as f64).round() as usize).max(8);
        let dims = [n; 3];
        validate_dims(dims)?;
        let mut s = seed ^ 0x9e37_79b9_7f4a_7c15;
        let mut rnd = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let f = n as f32 / BASE_DIMS as f32;
        let tubes = (0..TUBES)
            .map(|_| {
                let a: [f32; 3] = std::array::from_fn(|_| (0.05 + 0.9 * rnd()) * n as f32);
                let len = (60.0 + 100.0 * rnd()) * f;
                let (th, ph) = (rnd() * std::f32::consts::TAU, (2.0 * rnd() - 1.0).acos());
                let dir = [ph.sin() * th.cos(), ph.sin() * th.sin(), ph.cos()];
                let b = std::array::from_fn(|i| (a[i] + len * dir[i]).clamp(0.0, (n - 1) as f32));
                Tube {
                    a,
                    b,
                    radius: (3.0 + 3.0 * rnd()) * f,
                    rim: 1.5 * f.max(1.0),
                }
            })
            .collect();
        Ok(SparseTubes {
            dims,
            scale,
            seed,
            tubes,
        })
    }

    /// The colormap it is meant to be viewed with: the rims faint, the cores bright.
    pub fn colormap() -> TransferFunction {
        let p = |value: f32, rgba: [f32; 4]| ControlPoint { value, rgba };
        TransferFunction::from_points(
            &[
                p(0.0, [0.0; 4]),
                p(8000.0, [0.1, 0.2, 0.6, 0.0]),
                p(BRIGHT as f32, [0.3, 0.6, 1.0, 0.3]),
                p(PEAK, [1.0, 0.9, 0.6, 0.9]),
                p(65535.0, [1.0, 1.0, 1.0, 1.0]),
            ],
            super::transfer::DEFAULT_ENTRIES,
        )
        .expect("a valid built-in colormap")
    }
}

impl ChunkSource for SparseTubes {
    fn dims(&self) -> [usize; 3] {
        self.dims
    }

    fn chunk_shape(&self) -> [usize; 3] {
        [CHUNK; 3]
    }

    fn voxel_type(&self) -> VoxelType {
        VoxelType::U16
    }

    fn world_from_voxel(&self) -> glam::DMat4 {
        glam::DMat4::IDENTITY
    }

    fn identity(&self) -> String {
        format!(
            "generator:{NAME}:v1:scale={}:seed={}",
            self.scale, self.seed
        )
    }

    fn describe(&self) -> String {
        format!("{NAME} at scale {}", self.scale)
    }

    fn read_chunk(&self, chunk: [usize; 3]) -> Result<VoxelData> {
        let grid = self.chunk_grid();
        if (0..3).any(|a| chunk[a] >= grid[a]) {
            return Err(Error::invalid(
                "chunk",
                format!(
                    "chunk {chunk:?} of {} is outside its grid {grid:?}",
                    self.describe()
                ),
            ));
        }
        let (lo, size) = self.chunk_box(chunk);
        let mut out = vec![0u16; size.iter().product()];
        let hi: [f32; 3] = std::array::from_fn(|a| (lo[a] + size[a] - 1) as f32);
        for t in &self.tubes {
            let (blo, bhi) = t.bounds();
            if (0..3).any(|a| bhi[a] < lo[a] as f32 || blo[a] > hi[a]) {
                continue;
            }
            // Only the part of the chunk inside the tube's box.
            let r: [(usize, usize); 3] = std::array::from_fn(|a| {
                let from = (blo[a].max(lo[a] as f32).ceil() as usize).max(lo[a]) - lo[a];
                let to = (bhi[a].min(hi[a]).floor() as usize).min(lo[a] + size[a] - 1) - lo[a];
                (from, to)
            });
            for z in r[2].0..=r[2].1 {
                for y in r[1].0..=r[1].1 {
                    let row = (z * size[1] + y) * size[0];
                    for x in r[0].0..=r[0].1 {
                        let p = [(lo[0] + x) as f32, (lo[1] + y) as f32, (lo[2] + z) as f32];
                        let v = t.value(p).round() as u16;
                        let o = &mut out[row + x];
                        *o = (*o).max(v);
                    }
                }
            }
        }
        Ok(VoxelData::U16(out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_are_independent_and_sparse() {
        let g = SparseTubes::new(0.25, 3).unwrap();
        assert_eq!(g.dims(), [128; 3]);
        let grid = g.chunk_grid();
        let (mut bright, mut total) = (0u64, 0u64);
        let mut first = Vec::new();
        for z in 0..grid[2] {
            for y in 0..grid[1] {
                for x in 0..grid[0] {
                    let VoxelData::U16(d) = g.read_chunk([x, y, z]).unwrap() else {
                        panic!("u16");
                    };
                    bright += d.iter().filter(|&&v| v >= BRIGHT).count() as u64;
                    total += d.len() as u64;
                    first.push(d);
                }
            }
        }
        let f = bright as f64 / total as f64;
        assert!((0.0005..0.01).contains(&f), "bright fraction {f}");
        // Generating again, in another order, gives the same samples.
        let VoxelData::U16(d) = g.read_chunk([1, 1, 1]).unwrap() else {
            panic!()
        };
        assert_eq!(d, first[1 + 2 * (1 + 2)]);
        assert!(g.read_chunk([2, 0, 0]).is_err());
        assert!(SparseTubes::new(9.0, 1).is_err());
    }
}
