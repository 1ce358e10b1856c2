//! The min/max pyramid (SPEC §2): per level, the range of values each cell can take.
//!
//! Built once per volume and independent of the colormap. Values are stored as 16-bit
//! codes: u8 and u16 data exactly, f32 data quantised over the volume's range with the
//! minimum rounded down and the maximum rounded up, so every stored range contains the
//! true one and relevance stays conservative.

use rayon::prelude::*;

use super::error::{Error, Result};
use super::volume::{Volume, VoxelData};

/// Maps 16-bit codes back to data units: `value = offset + code·scale`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Codec {
    pub offset: f32,
    pub scale: f32,
}

impl Codec {
    /// Data value of a code.
    #[inline]
    pub fn value(&self, code: u16) -> f32 {
        self.offset + code as f32 * self.scale
    }
}

/// One level: `dims` cells, each standing for `scale` finest cells per axis (partial at
/// the upper border).
#[derive(Clone, Debug)]
pub struct Level {
    pub dims: [u32; 3],
    pub scale: [u32; 3],
    /// `[min, max]` codes per cell, x fastest.
    pub minmax: Vec<[u16; 2]>,
}

impl Level {
    /// Linear index of cell (i, j, k).
    #[inline]
    pub fn index(&self, i: u32, j: u32, k: u32) -> usize {
        i as usize + self.dims[0] as usize * (j as usize + self.dims[1] as usize * k as usize)
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.minmax.len()
    }

    /// True when the level has no cells.
    pub fn is_empty(&self) -> bool {
        self.minmax.is_empty()
    }
}

/// How the pyramid is built.
#[derive(Clone, Copy, Debug)]
pub struct PyramidOptions {
    /// Cells merged per axis from one level to the next coarser (each ≥ 2).
    pub factor: [u32; 3],
    /// Stop before a level would have an axis shorter than this many cells.
    pub min_extent: u32,
    /// Upper bound on the number of levels, finest included.
    pub max_levels: u32,
}

impl Default for PyramidOptions {
    fn default() -> Self {
        PyramidOptions {
            factor: [2; 3],
            min_extent: 8,
            max_levels: 16,
        }
    }
}

/// Min/max per cell at every level; `levels[0]` is the coarsest (Λ₀), the last the
/// finest (Λ_max, one entry per cell of the volume).
#[derive(Clone, Debug)]
pub struct Pyramid {
    pub levels: Vec<Level>,
    pub codec: Codec,
}

impl Pyramid {
    /// Builds the pyramid in parallel over z-slabs. `progress(done, total)` is called as
    /// levels complete.
    pub fn build(
        volume: &Volume,
        opts: PyramidOptions,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<Self> {
        if opts.factor.iter().any(|&f| f < 2) {
            return Err(Error::invalid(
                "pyramid factor",
                format!("{:?}; each must be ≥ 2", opts.factor),
            ));
        }
        if opts.max_levels == 0 {
            return Err(Error::invalid(
                "pyramid levels",
                "at least one level is needed",
            ));
        }
        let (finest, codec) = finest_level(volume);
        let mut levels = vec![finest];
        loop {
            let last = &levels[levels.len() - 1];
            let next: [u32; 3] = [0, 1, 2].map(|a| last.dims[a].div_ceil(opts.factor[a]));
            if levels.len() as u32 >= opts.max_levels
                || next.iter().any(|&n| n < opts.min_extent.max(1))
                || next == last.dims
            {
                break;
            }
            let coarser = coarsen(last, opts.factor);
            levels.push(coarser);
            progress(levels.len() as u64, opts.max_levels as u64);
        }
        levels.reverse();
        Ok(Pyramid { levels, codec })
    }

    /// The finest level.
    pub fn finest(&self) -> &Level {
        &self.levels[self.levels.len() - 1]
    }

    /// Bytes held by all levels.
    pub fn bytes(&self) -> u64 {
        self.levels.iter().map(|l| l.minmax.len() as u64 * 4).sum()
    }

    /// Bytes [`Pyramid::build`] allocates for a volume of `dims` samples, without
    /// building it (the memory gate's estimate): 4 bytes per cell of every level, the
    /// levels following the same stopping rule as `build`.
    pub fn estimated_bytes(dims: [usize; 3], opts: &PyramidOptions) -> u64 {
        let mut level: [u64; 3] = dims.map(|n| n.saturating_sub(1) as u64);
        let mut total = level.iter().product::<u64>().saturating_mul(4);
        let factor = opts.factor.map(|f| f.max(2) as u64);
        for _ in 1..opts.max_levels.max(1) {
            let next: [u64; 3] = [0, 1, 2].map(|a| level[a].div_ceil(factor[a]));
            if next.iter().any(|&n| n < opts.min_extent.max(1) as u64) || next == level {
                break;
            }
            total = total.saturating_add(next.iter().product::<u64>().saturating_mul(4));
            level = next;
        }
        total
    }
}

/// The codec of a volume and a function that encodes one sample as `[min, max]` codes.
fn finest_level(volume: &Volume) -> (Level, Codec) {
    let [nx, ny, nz] = volume.dims();
    let cdims = [nx - 1, ny - 1, nz - 1];
    let cells_per_layer = cdims[0] * cdims[1];
    let mut minmax = huge_vec(cells_per_layer * cdims[2]);
    let (lo, hi) = volume.range();
    let codec = match volume.data() {
        VoxelData::F32(_) => Codec {
            offset: lo,
            scale: if hi > lo { (hi - lo) / 65535.0 } else { 1.0 },
        },
        _ => Codec {
            offset: 0.0,
            scale: 1.0,
        },
    };
    // Per cell layer k: min/max over the four sample rows (j, j+1) × (k, k+1), then over
    // (i, i+1). Samples are turned into [lo, hi] codes first.
    minmax
        .par_chunks_mut(cells_per_layer)
        .enumerate()
        .for_each(|(k, out)| {
            let mut row_lo = vec![0u16; nx];
            let mut row_hi = vec![0u16; nx];
            for j in 0..cdims[1] {
                row_lo.iter_mut().for_each(|x| *x = u16::MAX);
                row_hi.iter_mut().for_each(|x| *x = 0);
                for (dj, dk) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let start = volume.index(0, j + dj, k + dk);
                    // Zipped iterators (no indexing) so the loops vectorise.
                    let rows = row_lo.iter_mut().zip(row_hi.iter_mut());
                    match volume.data() {
                        VoxelData::U8(v) => {
                            for ((lo, hi), &s) in rows.zip(&v[start..start + nx]) {
                                *lo = (*lo).min(s as u16);
                                *hi = (*hi).max(s as u16);
                            }
                        }
                        VoxelData::U16(v) => {
                            for ((lo, hi), &s) in rows.zip(&v[start..start + nx]) {
                                *lo = (*lo).min(s);
                                *hi = (*hi).max(s);
                            }
                        }
                        VoxelData::F32(v) => {
                            let inv = 1.0 / codec.scale;
                            for ((lo, hi), &s) in rows.zip(&v[start..start + nx]) {
                                let t = ((s - codec.offset) * inv).clamp(0.0, 65535.0);
                                *lo = (*lo).min(t.floor() as u16);
                                *hi = (*hi).max(t.ceil() as u16);
                            }
                        }
                    }
                }
                let dst = &mut out[j * cdims[0]..(j + 1) * cdims[0]];
                for ((d, lo), hi) in dst.iter_mut().zip(row_lo.windows(2)).zip(row_hi.windows(2)) {
                    *d = [lo[0].min(lo[1]), hi[0].max(hi[1])];
                }
            }
        });
    let level = Level {
        dims: cdims.map(|n| n as u32),
        scale: [1; 3],
        minmax,
    };
    (level, codec)
}

/// A zeroed vector of `n` entries. Large levels are hundreds of MB: on Linux the
/// kernel is asked for transparent huge pages before the first touch, which cuts the
/// page faults of the first write 512-fold.
fn huge_vec(n: usize) -> Vec<[u16; 2]> {
    // `vec!` of zeros is calloc: large blocks come straight from mmap, untouched.
    let mut v: Vec<[u16; 2]> = vec![[0, 0]; n];
    #[cfg(target_os = "linux")]
    if n * 4 >= 1 << 22 {
        let page = 4096usize;
        let start = v.as_mut_ptr() as usize;
        let aligned = start.next_multiple_of(page);
        let len = (n * 4).saturating_sub(aligned - start) / page * page;
        // SAFETY: the range lies inside the vector's own allocation; MADV_HUGEPAGE only
        // changes how the kernel backs it, never its contents.
        unsafe {
            libc::madvise(aligned as *mut libc::c_void, len, libc::MADV_HUGEPAGE);
        }
    }
    v
}

fn coarsen(fine: &Level, f: [u32; 3]) -> Level {
    let dims: [u32; 3] = [0, 1, 2].map(|a| fine.dims[a].div_ceil(f[a]));
    let layer = (dims[0] * dims[1]) as usize;
    let mut minmax = huge_vec(layer * dims[2] as usize);
    let nx = fine.dims[0] as usize;
    minmax
        .par_chunks_mut(layer)
        .enumerate()
        .for_each(|(k, out)| {
            let k = k as u32;
            // Per coarse row: merge the f_y·f_z fine rows element-wise into `lo`/`hi`
            // (separate arrays so the loops vectorise), then f_x neighbours per coarse cell.
            let mut lo = vec![0u16; nx];
            let mut hi = vec![0u16; nx];
            for j in 0..dims[1] {
                lo.fill(u16::MAX);
                hi.fill(0);
                for fk in k * f[2]..((k + 1) * f[2]).min(fine.dims[2]) {
                    for fj in j * f[1]..((j + 1) * f[1]).min(fine.dims[1]) {
                        let start = fine.index(0, fj, fk);
                        let src = &fine.minmax[start..start + nx];
                        for ((l, h), m) in lo.iter_mut().zip(hi.iter_mut()).zip(src) {
                            *l = (*l).min(m[0]);
                            *h = (*h).max(m[1]);
                        }
                    }
                }
                let dst = &mut out[(j * dims[0]) as usize..((j + 1) * dims[0]) as usize];
                let fx = f[0] as usize;
                for ((d, l), h) in dst.iter_mut().zip(lo.chunks(fx)).zip(hi.chunks(fx)) {
                    *d = [
                        l.iter().copied().fold(u16::MAX, u16::min),
                        h.iter().copied().fold(0, u16::max),
                    ];
                }
            }
        });
    Level {
        dims,
        scale: [0, 1, 2].map(|a| fine.scale[a] * f[a]),
        minmax,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::volume::VoxelData;

    fn random_volume(dims: [usize; 3], seed: u64) -> Volume {
        let mut s = seed;
        let n = dims.iter().product();
        let data = (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 56) as u8
            })
            .collect();
        Volume::new(dims, [1.0; 3], VoxelData::U8(data)).unwrap()
    }

    #[test]
    fn levels_bound_their_cells_exactly() {
        let v = random_volume([23, 17, 20], 7);
        let opts = PyramidOptions {
            factor: [2, 3, 2],
            min_extent: 2,
            max_levels: 8,
        };
        let p = Pyramid::build(&v, opts, &|_, _| {}).unwrap();
        assert!(p.levels.len() >= 3);
        let finest = p.finest();
        assert_eq!(finest.dims, [22, 16, 19]);
        for level in &p.levels {
            for k in 0..level.dims[2] {
                for j in 0..level.dims[1] {
                    for i in 0..level.dims[0] {
                        // Brute force: min/max over all samples of the finest cells below.
                        let (mut lo, mut hi) = (u16::MAX, 0);
                        let s = level.scale;
                        for z in k * s[2]..=((k + 1) * s[2]).min(finest.dims[2]) {
                            for y in j * s[1]..=((j + 1) * s[1]).min(finest.dims[1]) {
                                for x in i * s[0]..=((i + 1) * s[0]).min(finest.dims[0]) {
                                    let val = v.value(x as usize, y as usize, z as usize) as u16;
                                    lo = lo.min(val);
                                    hi = hi.max(val);
                                }
                            }
                        }
                        assert_eq!(
                            level.minmax[level.index(i, j, k)],
                            [lo, hi],
                            "cell {i},{j},{k} scale {s:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn float_codes_contain_the_true_range() {
        let data: Vec<f32> = (0..27).map(|i| (i as f32 * 0.37).sin()).collect();
        let v = Volume::new([3, 3, 3], [1.0; 3], VoxelData::F32(data)).unwrap();
        let p = Pyramid::build(&v, PyramidOptions::default(), &|_, _| {}).unwrap();
        let l = p.finest();
        for k in 0..2 {
            for j in 0..2 {
                for i in 0..2 {
                    let [lo, hi] = l.minmax[l.index(i, j, k)];
                    for c in 0..8u32 {
                        let x = v.value(
                            (i + (c & 1)) as usize,
                            (j + ((c >> 1) & 1)) as usize,
                            (k + (c >> 2)) as usize,
                        );
                        assert!(p.codec.value(lo) <= x + 1e-6 && x <= p.codec.value(hi) + 1e-6);
                    }
                }
            }
        }
        assert!(
            Pyramid::build(
                &v,
                PyramidOptions {
                    factor: [1, 2, 2],
                    ..Default::default()
                },
                &|_, _| {}
            )
            .is_err()
        );
    }
}
