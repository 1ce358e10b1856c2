//! The min/max pyramid (SPEC §2): per level, the range of values each cell can take.
//!
//! Built once per volume and independent of the colormap. Values are stored as 16-bit
//! codes: u8 and u16 data exactly, f32 data quantised over the volume's range with the
//! minimum rounded down and the maximum rounded up, so every stored range contains the
//! true one and relevance stays conservative.

use rayon::prelude::*;

use super::brick::CellBox;
use super::error::{Error, Result};
use super::volume::{Volume, VoxelData, VoxelType};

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

    /// Where a float sample lies on the code scale, clamped to it: its codes are
    /// `floor ..= ceil` of this (the minimum rounded down, the maximum up). The one
    /// formula for every reader of f32 samples (the pyramid and the tagging's bit path
    /// must agree on each sample).
    #[inline]
    pub fn position(&self, x: f32) -> f32 {
        ((x - self.offset) * (1.0 / self.scale)).clamp(0.0, 65535.0)
    }

    /// The codes of a `[min, max]` range of samples of `voxel_type` (data units): the
    /// values themselves for integers, the positions rounded outwards for floats.
    #[inline]
    pub fn codes(&self, voxel_type: VoxelType, [lo, hi]: [f32; 2]) -> [u16; 2] {
        match voxel_type {
            VoxelType::F32 => [
                self.position(lo).floor() as u16,
                self.position(hi).ceil() as u16,
            ],
            _ => [lo as u16, hi as u16],
        }
    }
}

/// One level: `dims` cells, each standing for `scale` finest cells per axis (partial at
/// the upper border).
#[derive(Clone, Debug)]
pub struct Level {
    pub dims: [u32; 3],
    pub scale: [u32; 3],
    /// `[min, max]` codes per cell, x fastest; empty for a level that is not stored
    /// (see [`Level::is_stored`]): its ranges are read from the samples when needed.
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
        self.dims.iter().map(|&n| n as usize).product()
    }

    /// True when the level has no cells.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// True when the ranges are stored (else computed from the samples on demand).
    pub fn is_stored(&self) -> bool {
        !self.minmax.is_empty() || self.is_empty()
    }
}

/// How the pyramid is built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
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

/// Finest cells per stored cell at least: levels finer than this are not stored, so
/// the pyramid of a u8 volume takes at most 4/32 byte per cell (factor 2: the levels of
/// scale 1 and 2 are virtual, the first stored one has scale 4, 1/16 byte per cell).
pub const MIN_STORED_CELLS: u64 = 32;

/// Min/max per cell at every level; `levels[0]` is the coarsest (Λ₀), the last the
/// finest (Λ_max, one entry per cell of the volume). Fine levels (fewer than
/// [`MIN_STORED_CELLS`] finest cells per cell) are not stored: [`Pyramid::cells`] reads
/// their ranges from the samples, which is what keeps the pyramid at a fraction of the
/// volume's bytes.
#[derive(Clone, Debug)]
pub struct Pyramid {
    pub levels: Vec<Level>,
    pub codec: Codec,
}

/// Level shapes (dims, scale) of a pyramid over `cells`, coarsest first.
fn shapes(cells: [u32; 3], opts: &PyramidOptions) -> Vec<([u32; 3], [u32; 3])> {
    let mut out = vec![(cells, [1u32; 3])];
    loop {
        let (dims, scale) = out[out.len() - 1];
        let next: [u32; 3] = [0, 1, 2].map(|a| dims[a].div_ceil(opts.factor[a]));
        if out.len() as u32 >= opts.max_levels
            || next.iter().any(|&n| n < opts.min_extent.max(1))
            || next == dims
        {
            break;
        }
        out.push((next, [0, 1, 2].map(|a| scale[a] * opts.factor[a])));
    }
    out.reverse();
    out
}

/// True when a level of `scale` is stored; the coarsest always is.
fn stored(scale: [u32; 3], coarsest: bool) -> bool {
    coarsest || scale.iter().map(|&s| s as u64).product::<u64>() >= MIN_STORED_CELLS
}

impl Pyramid {
    /// Builds the pyramid in parallel over z-slabs: the finest stored level straight
    /// from the samples, the coarser ones from it. `progress(done, total)` is called as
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
        let d = volume.dims();
        let cells = [0, 1, 2].map(|a| (d[a] - 1) as u32);
        let codec = codec_of(volume);
        let shapes = shapes(cells, &opts);
        let n = shapes.len();
        let mut levels: Vec<Level> = Vec::with_capacity(n);
        // Finest first: virtual levels, then the first stored one from the samples,
        // then coarsening.
        for (idx, &(dims, scale)) in shapes.iter().enumerate().rev() {
            let level = if !stored(scale, idx == 0) {
                Level {
                    dims,
                    scale,
                    minmax: Vec::new(),
                }
            } else if let Some(prev) = levels.last().filter(|l| l.is_stored()) {
                let f = [0, 1, 2].map(|a| scale[a] / prev.scale[a]);
                coarsen(prev, f)
            } else {
                let region = CellBox::new([0; 3], dims);
                Level {
                    dims,
                    scale,
                    minmax: from_samples(volume, codec, scale, &region, true),
                }
            };
            levels.push(level);
            progress(levels.len() as u64, n as u64);
        }
        levels.reverse();
        Ok(Pyramid { levels, codec })
    }

    /// Bytes [`Pyramid::build`] allocates for a volume of `dims` samples: the stored
    /// levels (the memory gate before loading counts this).
    pub fn estimated_bytes(dims: [usize; 3], opts: &PyramidOptions) -> u64 {
        if dims.iter().any(|&n| n < 2) || opts.factor.iter().any(|&f| f < 2) {
            return 0;
        }
        let cells = dims.map(|n| (n - 1) as u32);
        shapes(cells, opts)
            .iter()
            .enumerate()
            .filter(|(i, (_, s))| stored(*s, *i == 0))
            .map(|(_, (d, _))| d.iter().map(|&n| n as u64).product::<u64>() * 4)
            .sum()
    }

    /// A pyramid of per-cell tags (0 or 1, x fastest over the finest cells) with the
    /// level shapes of `shape`, every level stored, so that [`Pyramid::cells`] and
    /// [`Pyramid::range`] never read samples: a cell's range is `[0, 0]`, `[1, 1]` or
    /// `[0, 1]` by whether none, all or some of its finest cells are tagged. With
    /// [`crate::core::relevance::Relevance::marks`] it feeds the unchanged bricking
    /// code with a precomputed relevance (the union over the channels of a stack).
    pub fn of_tags(shape: &Pyramid, tags: &[bool]) -> Result<Self> {
        let finest = shape.finest();
        if tags.len() != finest.len() {
            return Err(Error::invalid(
                "tags",
                format!("{} tags for {} cells", tags.len(), finest.len()),
            ));
        }
        let mut levels = vec![Level {
            dims: finest.dims,
            scale: finest.scale,
            minmax: tags.iter().map(|&t| [t as u16; 2]).collect(),
        }];
        for l in shape.levels.iter().rev().skip(1) {
            let prev = &levels[levels.len() - 1];
            let f = [0, 1, 2].map(|a| l.scale[a] / prev.scale[a]);
            let next = coarsen(prev, f);
            debug_assert_eq!(next.dims, l.dims);
            levels.push(next);
        }
        levels.reverse();
        Ok(Pyramid {
            levels,
            codec: Codec {
                offset: 0.0,
                scale: 1.0,
            },
        })
    }

    /// Recomputes the stored entries over `cells` (finest cells) from `volume`, as
    /// [`Pyramid::build`] would compute them: the finest stored level's cells that
    /// contain one of `cells` from the samples, each coarser level's from the level
    /// below. What a chunk-backed volume needs when some chunks' cells changed rule
    /// ([`super::lazy`]), at the cost of those cells instead of the whole volume.
    pub fn refresh(&mut self, volume: &Volume, cells: &CellBox) {
        let codec = self.codec;
        let mut finer: Option<usize> = None;
        for l in (0..self.levels.len()).rev() {
            if self.levels[l].minmax.is_empty() {
                continue;
            }
            let (upto, finer_levels) = self.levels.split_at_mut(l + 1);
            let level = &mut upto[l];
            let s = level.scale;
            let region = CellBox::new(
                [0, 1, 2].map(|a| (cells.lo[a] / s[a]).min(level.dims[a])),
                [0, 1, 2].map(|a| cells.hi[a].div_ceil(s[a]).min(level.dims[a])),
            );
            if region.volume() == 0 {
                return;
            }
            let fresh = match finer {
                None => from_samples(volume, codec, s, &region, true),
                Some(f) => coarse_cells(&finer_levels[f - l - 1], s, &region),
            };
            let sx = region.size()[0] as usize;
            let sy = region.size()[1] as usize;
            for (n, row) in fresh.chunks(sx).enumerate() {
                let (j, k) = (
                    region.lo[1] + (n % sy) as u32,
                    region.lo[2] + (n / sy) as u32,
                );
                let at = level.index(region.lo[0], j, k);
                level.minmax[at..at + sx].copy_from_slice(row);
            }
            finer = Some(l);
        }
    }

    /// The finest level.
    pub fn finest(&self) -> &Level {
        &self.levels[self.levels.len() - 1]
    }

    /// Bytes held by all levels.
    pub fn bytes(&self) -> u64 {
        self.levels.iter().map(|l| l.minmax.len() as u64 * 4).sum()
    }

    /// `[min, max]` codes of the cells of `region` (level coordinates) at level `l`,
    /// x fastest: copied from a stored level, read from `volume`'s samples otherwise.
    pub fn cells(&self, volume: &Volume, l: usize, region: &CellBox) -> Vec<[u16; 2]> {
        let level = &self.levels[l];
        if !level.is_stored() {
            return from_samples(volume, self.codec, level.scale, region, false);
        }
        let sx = region.size()[0] as usize;
        let mut out = Vec::with_capacity(region.volume() as usize);
        for k in region.lo[2]..region.hi[2] {
            for j in region.lo[1]..region.hi[1] {
                let start = level.index(region.lo[0], j, k);
                out.extend_from_slice(&level.minmax[start..start + sx]);
            }
        }
        out
    }

    /// A range containing [`Pyramid::range`]'s, from stored entries only: a level read
    /// from the samples takes the cells of the finest stored level that cover `region`
    /// (a coarse cell's range holds its finer cells'), so nothing is read.
    pub fn covering_range(&self, volume: &Volume, l: usize, region: &CellBox) -> [u16; 2] {
        let level = &self.levels[l];
        let stored = (0..l).rev().find(|&s| !self.levels[s].minmax.is_empty());
        let Some(s) = stored.filter(|_| !level.is_stored()) else {
            return self.range(volume, l, region);
        };
        let coarse = &self.levels[s];
        let f = [0, 1, 2].map(|a| coarse.scale[a] / level.scale[a]);
        let b = CellBox::new(
            [0, 1, 2].map(|a| region.lo[a] / f[a]),
            [0, 1, 2].map(|a| region.hi[a].div_ceil(f[a])),
        );
        self.range(volume, s, &b)
    }

    /// `[min of mins, max of maxes]` over `region` at level `l`.
    pub fn range(&self, volume: &Volume, l: usize, region: &CellBox) -> [u16; 2] {
        let level = &self.levels[l];
        let fold = |r: [u16; 2], m: &[u16; 2]| [r[0].min(m[0]), r[1].max(m[1])];
        if !level.is_stored() && volume.resident().is_some() {
            // Chunk-backed: the union of the cells' ranges as the resident rule gives them.
            return self
                .cells(volume, l, region)
                .iter()
                .fold([u16::MAX, 0], fold);
        }
        if !level.is_stored() {
            // The union of the cells' ranges is the range of the samples they span.
            let d = volume.dims();
            let lo = [0, 1, 2].map(|a| region.lo[a] as usize * level.scale[a] as usize);
            let hi =
                [0, 1, 2].map(|a| (region.hi[a] as usize * level.scale[a] as usize).min(d[a] - 1));
            if (0..3).any(|a| region.hi[a] <= region.lo[a]) {
                return [u16::MAX, 0];
            }
            let (mut l, mut h) = (
                vec![u16::MAX; hi[0] - lo[0] + 1],
                vec![0u16; hi[0] - lo[0] + 1],
            );
            for z in lo[2]..=hi[2] {
                for y in lo[1]..=hi[1] {
                    fold_row(
                        volume.data(),
                        self.codec,
                        volume.index(lo[0], y, z),
                        &mut l,
                        &mut h,
                    );
                }
            }
            return [
                l.iter().copied().fold(u16::MAX, u16::min),
                h.iter().copied().fold(0, u16::max),
            ];
        }
        let mut r = [u16::MAX, 0];
        for k in region.lo[2]..region.hi[2] {
            for j in region.lo[1]..region.hi[1] {
                let start = level.index(region.lo[0], j, k);
                r = level.minmax[start..start + region.size()[0] as usize]
                    .iter()
                    .fold(r, fold);
            }
        }
        r
    }
}

/// The codec of a volume: identity for integers, the value range over 16 bits for f32.
fn codec_of(volume: &Volume) -> Codec {
    codec_for(volume.voxel_type(), volume.range())
}

/// The codec of a volume of `voxel_type` whose samples span `(lo, hi)`.
pub fn codec_for(voxel_type: VoxelType, (lo, hi): (f32, f32)) -> Codec {
    match voxel_type {
        VoxelType::F32 => Codec {
            offset: lo,
            scale: if hi > lo { (hi - lo) / 65535.0 } else { 1.0 },
        },
        _ => Codec {
            offset: 0.0,
            scale: 1.0,
        },
    }
}

/// `[min, max]` codes of the cells of `region` at a level of `scale`, read from the
/// samples: cell `(i, j, k)` spans samples `i·s ..= min((i+1)·s, n−1)` per axis. Per
/// output row, the sample rows below it are folded element-wise (vectorised), then
/// each cell's window along x. `parallel`: over output layers (whole-level builds).
fn from_samples(
    volume: &Volume,
    codec: Codec,
    scale: [u32; 3],
    region: &CellBox,
    parallel: bool,
) -> Vec<[u16; 2]> {
    if let Some(r) = volume.resident() {
        return r.cell_codes(codec, scale, region, parallel);
    }
    let [sx, sy, _] = region.size().map(|n| n as usize);
    let layer = sx * sy;
    let mut out = huge_vec(region.volume() as usize);
    if layer == 0 {
        return out;
    }
    let dims = volume.dims();
    let s = scale.map(|v| v as usize);
    let x0 = region.lo[0] as usize * s[0];
    let x1 = (region.hi[0] as usize * s[0]).min(dims[0] - 1);
    let width = x1 - x0 + 1;
    let one_layer = |kk: usize, dst: &mut [[u16; 2]]| {
        let k = region.lo[2] as usize + kk;
        let mut lo = vec![0u16; width];
        let mut hi = vec![0u16; width];
        for jj in 0..sy {
            let j = region.lo[1] as usize + jj;
            lo.fill(u16::MAX);
            hi.fill(0);
            for z in k * s[2]..=((k + 1) * s[2]).min(dims[2] - 1) {
                for y in j * s[1]..=((j + 1) * s[1]).min(dims[1] - 1) {
                    let start = volume.index(x0, y, z);
                    fold_row(volume.data(), codec, start, &mut lo, &mut hi);
                }
            }
            let row = &mut dst[jj * sx..(jj + 1) * sx];
            if s[0] == 1 {
                // The finest level: neighbour pairs, zipped so the loop vectorises.
                let pairs = lo.windows(2).zip(hi.windows(2));
                for (d, (l, h)) in row.iter_mut().zip(pairs) {
                    *d = [l[0].min(l[1]), h[0].max(h[1])];
                }
                continue;
            }
            for (ii, d) in row.iter_mut().enumerate() {
                let a = ii * s[0];
                let b = ((ii + 1) * s[0]).min(width - 1);
                *d = [
                    lo[a..=b].iter().copied().fold(u16::MAX, u16::min),
                    hi[a..=b].iter().copied().fold(0, u16::max),
                ];
            }
        }
    };
    for_each_layer(&mut out, layer, parallel, one_layer);
    out
}

/// Folds one sample row starting at `start` into per-sample `[lo, hi]` codes.
#[inline]
fn fold_row(data: &VoxelData, codec: Codec, start: usize, lo: &mut [u16], hi: &mut [u16]) {
    let n = lo.len();
    // Zipped iterators (no indexing) so the loops vectorise.
    let rows = lo.iter_mut().zip(hi.iter_mut());
    match data {
        VoxelData::U8(v) => {
            for ((l, h), &x) in rows.zip(&v[start..start + n]) {
                *l = (*l).min(x as u16);
                *h = (*h).max(x as u16);
            }
        }
        VoxelData::U16(v) => {
            for ((l, h), &x) in rows.zip(&v[start..start + n]) {
                *l = (*l).min(x);
                *h = (*h).max(x);
            }
        }
        VoxelData::F32(v) => {
            for ((l, h), &x) in rows.zip(&v[start..start + n]) {
                let t = codec.position(x);
                *l = (*l).min(t.floor() as u16);
                *h = (*h).max(t.ceil() as u16);
            }
        }
    }
}

/// Calls `f(kk, layer)` for each layer (`layer` entries) of `out`, in parallel over
/// layers when `parallel`.
pub(crate) fn for_each_layer<T: Send>(
    out: &mut [T],
    layer: usize,
    parallel: bool,
    f: impl Fn(usize, &mut [T]) + Sync,
) {
    if parallel {
        out.par_chunks_mut(layer)
            .enumerate()
            .for_each(|(kk, dst)| f(kk, dst));
    } else {
        for (kk, dst) in out.chunks_mut(layer).enumerate() {
            f(kk, dst);
        }
    }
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

/// The entries over `region` of the level of `scale` above `fine`, folded from `fine`'s
/// (as [`coarsen`] does for a whole level), x fastest.
fn coarse_cells(fine: &Level, scale: [u32; 3], region: &CellBox) -> Vec<[u16; 2]> {
    let f = [0, 1, 2].map(|a| scale[a] / fine.scale[a]);
    let mut out = Vec::with_capacity(region.volume() as usize);
    for k in region.lo[2]..region.hi[2] {
        for j in region.lo[1]..region.hi[1] {
            for i in region.lo[0]..region.hi[0] {
                let lo = [i * f[0], j * f[1], k * f[2]];
                let hi: [u32; 3] = std::array::from_fn(|a| (lo[a] + f[a]).min(fine.dims[a]));
                let mut r = [u16::MAX, 0];
                for fk in lo[2]..hi[2] {
                    for fj in lo[1]..hi[1] {
                        let at = fine.index(lo[0], fj, fk);
                        for m in &fine.minmax[at..at + (hi[0] - lo[0]) as usize] {
                            r = [r[0].min(m[0]), r[1].max(m[1])];
                        }
                    }
                }
                out.push(r);
            }
        }
    }
    out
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
        let mut rng = crate::core::test_rng::Lcg::new(seed);
        let n = dims.iter().product();
        let data = (0..n).map(|_| (rng.next() >> 56) as u8).collect();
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
        // Stored and virtual levels alike.
        assert!(p.levels.iter().any(|l| !l.is_stored()) && p.levels.iter().any(|l| l.is_stored()));
        for (li, level) in p.levels.iter().enumerate() {
            let all = p.cells(&v, li, &CellBox::new([0; 3], level.dims));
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
                        let b = CellBox::new([i, j, k], [i + 1, j + 1, k + 1]);
                        assert_eq!(p.range(&v, li, &b), [lo, hi]);
                        assert_eq!(
                            all[level.index(i, j, k)],
                            [lo, hi],
                            "cell {i},{j},{k} scale {s:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn covering_ranges_contain_the_exact_ones_and_are_exact_where_stored() {
        let v = random_volume([41, 23, 30], 9);
        let p = Pyramid::build(&v, PyramidOptions::default(), &|_, _| {}).unwrap();
        assert!(
            !p.finest().is_stored(),
            "the test needs levels read from samples"
        );
        let mut rng = crate::core::test_rng::Lcg::new(5);
        let mut next = |n: u32| (rng.bits() % n as u64) as u32;
        for l in 0..p.levels.len() {
            let d = p.levels[l].dims;
            for _ in 0..200 {
                let lo = d.map(&mut next);
                let hi = [0, 1, 2].map(|a| lo[a] + 1 + next(d[a] - lo[a]));
                let b = CellBox::new(lo, hi);
                let (exact, cover) = (p.range(&v, l, &b), p.covering_range(&v, l, &b));
                assert!(cover[0] <= exact[0] && exact[1] <= cover[1], "{l} {b:?}");
                if p.levels[l].is_stored() {
                    assert_eq!(cover, exact);
                }
            }
        }
    }

    /// Samples changed in a box: the pyramid refreshed over the cells that read them
    /// equals the pyramid built anew, at every stored level.
    #[test]
    fn refreshing_over_changed_cells_equals_a_fresh_build() {
        let mut rng = crate::core::test_rng::Lcg::new(3);
        let mut next = |n: usize| rng.below(n);
        for (dims, factor) in [([41, 23, 30], [2, 2, 2]), ([37, 50, 19], [2, 3, 2])] {
            let opts = PyramidOptions {
                factor,
                min_extent: 2,
                max_levels: 8,
            };
            let v = random_volume(dims, 4);
            let mut p = Pyramid::build(&v, opts, &|_, _| {}).unwrap();
            assert!(p.levels.iter().filter(|l| !l.minmax.is_empty()).count() >= 2);
            let VoxelData::U8(mut data) = v.data().clone() else {
                unreachable!()
            };
            for round in 0..12 {
                // A box of samples set to one value (low, high or mid-range).
                let lo: [usize; 3] = std::array::from_fn(|a| next(dims[a]));
                let hi: [usize; 3] = std::array::from_fn(|a| lo[a] + 1 + next(dims[a] - lo[a]));
                let value = [0u8, 255, 128][round % 3];
                for z in lo[2]..hi[2] {
                    for y in lo[1]..hi[1] {
                        let at = lo[0] + dims[0] * (y + dims[1] * z);
                        data[at..at + hi[0] - lo[0]].fill(value);
                    }
                }
                let changed = Volume::new(dims, [1.0; 3], VoxelData::U8(data.clone())).unwrap();
                // Cells whose windows hold a changed sample: one lower per axis.
                let cells = CellBox::new(
                    lo.map(|x| x.saturating_sub(1) as u32),
                    std::array::from_fn(|a| hi[a].min(dims[a] - 1) as u32),
                );
                p.refresh(&changed, &cells);
                let fresh = Pyramid::build(&changed, opts, &|_, _| {}).unwrap();
                for (l, (a, b)) in p.levels.iter().zip(&fresh.levels).enumerate() {
                    assert!(a.minmax == b.minmax, "{dims:?} round {round} level {l}");
                }
            }
        }
    }

    #[test]
    fn estimated_bytes_match_and_stay_small() {
        for dims in [[23, 17, 20], [65, 40, 33], [2, 2, 2], [200, 9, 130]] {
            let v = random_volume(dims, 3);
            let opts = PyramidOptions {
                min_extent: 2,
                ..Default::default()
            };
            let p = Pyramid::build(&v, opts, &|_, _| {}).unwrap();
            assert_eq!(p.bytes(), Pyramid::estimated_bytes(dims, &opts), "{dims:?}");
        }
        // A u8 volume of 10⁶ samples: pyramid under 1/4 of the samples' bytes.
        let opts = PyramidOptions::default();
        assert!(Pyramid::estimated_bytes([100, 100, 100], &opts) * 4 <= 1_000_000);
    }

    #[test]
    fn float_codes_contain_the_true_range() {
        let data: Vec<f32> = (0..27).map(|i| (i as f32 * 0.37).sin()).collect();
        let v = Volume::new([3, 3, 3], [1.0; 3], VoxelData::F32(data)).unwrap();
        let p = Pyramid::build(&v, PyramidOptions::default(), &|_, _| {}).unwrap();
        let l = p.finest();
        let all = p.cells(&v, p.levels.len() - 1, &CellBox::new([0; 3], l.dims));
        for k in 0..2 {
            for j in 0..2 {
                for i in 0..2 {
                    let [lo, hi] = all[l.index(i, j, k)];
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
