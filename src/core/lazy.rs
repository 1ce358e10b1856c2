//! Lazy loading of a chunked volume: only the chunks whose values the colormap can make
//! visible are read and kept, so memory follows the relevant chunks, not the volume.
//!
//! Per colormap ([`LazyVolume::prepare`]):
//! 1. relevance runs on the [`ChunkIndex`]: a chunk is needed when its cell range is
//!    relevant; it is made *complete* (see [`super::resident`]) by loading it and the
//!    upper neighbours its cells reach into;
//! 2. the pyramid is built on that snapshot ([`Volume::from_resident`]): its relevance
//!    tags equal the in-memory volume's, so AMR/octree give the same bricks;
//! 3. the chunks the bricks' samples touch (and a one-sample halo, what trilinear
//!    filtering at brick borders reads) are loaded too, and the returned volume
//!    serves the GPU upload and the ray caster from them.
//!
//! Chunks stay cached between colormaps (a change reads only the chunks newly needed);
//! when the cache passes its byte budget the least recently needed chunks that the
//! current colormap does not need are dropped. The pyramid changes only in the cells of
//! the chunks whose completeness changed: with none it is kept and the change
//! re-clusters through the AMR cache, as in memory; otherwise it is refreshed there
//! ([`Pyramid::refresh`]) while they are few, so reading a chunk or two costs those
//! chunks, not a whole build.

use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use super::amr::AmrCache;
use super::brick::CellBox;
use super::bricking::{self, BrickingOptions, Prepared};
use super::chunked::ChunkSource;
use super::chunkindex::ChunkIndex;
use super::error::{Error, Result};
use super::pyramid::{self, Pyramid, PyramidOptions};
use super::relevance::Relevance;
use super::resident::{Faces, Held, Resident};
use super::transfer::TransferFunction;
use super::volume::{Volume, VoxelData, VoxelType};

/// What the loader has read and dropped so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LoadCounters {
    /// Chunk reads from the source (a chunk read again after being dropped counts twice).
    pub chunks_read: u64,
    /// Bytes of those chunks (decoded samples).
    pub bytes_read: u64,
    /// Chunks dropped to stay within the budget.
    pub evicted: u64,
}

/// A chunked volume with a cache of chunks under a byte budget.
pub struct LazyVolume<'a> {
    source: &'a dyn ChunkSource,
    index: Arc<ChunkIndex>,
    cache: Vec<Option<(Held, u64)>>,
    cached_bytes: u64,
    tick: u64,
    budget: u64,
    counters: LoadCounters,
    /// Bumped whenever the held chunks change (a read, an eviction): snapshots of one
    /// generation hold the same samples, so they have the same pyramid.
    generation: u64,
    /// The last pyramid built, and the AMR hierarchy clustered on it.
    built: Option<Built>,
}

/// A pyramid of the snapshot of one generation.
struct Built {
    generation: u64,
    /// The snapshot's complete chunks ([`Resident::complete`]): the cells of the others
    /// took their chunk's range, so a later snapshot's pyramid differs from this one in
    /// the cells of the chunks whose flag changed, and nowhere else.
    complete: Vec<bool>,
    opts: PyramidOptions,
    pyramid: Arc<Pyramid>,
    amr: AmrCache,
}

/// Refreshing a pyramid in place ([`Pyramid::refresh`]) instead of building it anew
/// while the chunks to refresh hold at most this fraction of the cells. On sparse-tubes
/// at 512³ (512 chunks, all held, two threads) a build took 71 ms and refreshing 1, 32,
/// 128 and 256 chunks 0.2, 7.2, 29 and 60 ms: even at a quarter, well under a build.
const REFRESH_MAX_FRACTION: f64 = 0.25;

/// The cells (finest cell coordinates) of each chunk whose flag differs between
/// `before` and `after`.
fn changed_chunks(ix: &ChunkIndex, before: &[bool], after: &[bool]) -> Vec<CellBox> {
    let cells = ix.dims.map(|n| n.saturating_sub(1) as u32);
    (0..ix.len())
        .filter(|&c| before[c] != after[c])
        .map(|c| {
            let d = ix.coords(c);
            let lo: [u32; 3] = std::array::from_fn(|a| ((d[a] * ix.chunk[a]) as u32).min(cells[a]));
            let hi: [u32; 3] =
                std::array::from_fn(|a| (((d[a] + 1) * ix.chunk[a]) as u32).min(cells[a]));
            CellBox::new(lo, hi)
        })
        .filter(|b| b.volume() > 0)
        .collect()
}

/// The result of [`LazyVolume::prepare`].
pub struct LazyPrepared {
    /// The chunk-backed volume holding every chunk the bricks read.
    pub volume: Volume,
    pub pyramid: Arc<Pyramid>,
    /// The previous colormap's pyramid was kept (no chunk's completeness changed since:
    /// nothing was read or dropped, or nothing that completed or uncompleted a chunk).
    pub pyramid_reused: bool,
    /// Chunks whose cells the previous pyramid was refreshed over, when it was
    /// refreshed rather than built anew or kept (0 otherwise).
    pub pyramid_refreshed: usize,
    pub prepared: Prepared,
    /// Chunks whose cell range is relevant under the colormap.
    pub relevant_chunks: usize,
    /// Chunks this colormap needed in memory (relevant, their neighbours, the bricks').
    pub needed_chunks: usize,
    /// Of those, the chunks of which only the faces are held.
    pub faces_chunks: usize,
    /// Milliseconds spent reading chunks (both rounds).
    pub load_ms: f64,
    /// Milliseconds of the pyramid build on the resident chunks.
    pub pyramid_ms: f64,
}

impl<'a> LazyVolume<'a> {
    /// The loader of `source` with its `index`, keeping at most `budget_bytes` of
    /// decoded chunks (a colormap that needs more is refused).
    pub fn new(
        source: &'a dyn ChunkSource,
        index: Arc<ChunkIndex>,
        budget_bytes: u64,
    ) -> Result<Self> {
        if !index.matches(source) {
            return Err(Error::invalid(
                "chunk index",
                format!("the index does not describe {}", source.describe()),
            ));
        }
        let n = index.len();
        Ok(LazyVolume {
            source,
            index,
            cache: vec![None; n],
            cached_bytes: 0,
            tick: 0,
            budget: budget_bytes,
            counters: LoadCounters::default(),
            generation: 0,
            built: None,
        })
    }

    /// The chunk index.
    pub fn index(&self) -> &Arc<ChunkIndex> {
        &self.index
    }

    /// Reads and drops so far.
    pub fn counters(&self) -> LoadCounters {
        self.counters
    }

    /// Bytes of the chunks cached now.
    pub fn cached_bytes(&self) -> u64 {
        self.cached_bytes
    }

    /// Spacing of the volume (lengths of the affine's direction columns).
    fn spacing(&self) -> [f32; 3] {
        super::world::column_lengths(&self.source.world_from_voxel()).map(|l| l as f32)
    }

    /// Chunks (linear indices, ascending) whose cell range is relevant under `tf`:
    /// the same test, on the same codes, as the pyramid's.
    pub fn relevant_chunks(&self, tf: &TransferFunction, alpha_thres: f32) -> Vec<usize> {
        let ix = &*self.index;
        let codec = pyramid::codec_for(ix.voxel_type, ix.range);
        let code = |r: [f32; 2]| codec.codes(ix.voxel_type, r);
        let top = code([ix.range.1; 2])[1];
        let rel = Relevance::for_codes(tf, codec, top, self.spacing(), alpha_thres);
        (0..ix.len())
            .filter(|&c| {
                let r = ix.cells[c];
                r[0] <= r[1] && rel.test(code(r))
            })
            .collect()
    }

    /// `chunks` and the upper neighbours their cells reach into, ascending.
    pub fn with_neighbours(&self, chunks: &[usize]) -> Vec<usize> {
        let ix = &*self.index;
        let mut mark = vec![false; ix.len()];
        for &c in chunks {
            let d = ix.coords(c);
            for o in 0..8usize {
                let u: [usize; 3] = std::array::from_fn(|a| d[a] + (o >> a & 1));
                if (0..3).all(|a| u[a] < ix.grid[a]) {
                    mark[ix.linear(u)] = true;
                }
            }
        }
        (0..ix.len()).filter(|&c| mark[c]).collect()
    }

    /// Bytes of chunk `c` once decoded (`full`), or of its faces.
    fn chunk_bytes(&self, c: usize, full: bool) -> u64 {
        let (_, size) = self.source.chunk_box(self.index.coords(c));
        let ty = self.index.voxel_type;
        if full {
            size.iter().product::<usize>() as u64 * ty.size() as u64
        } else {
            Faces::bytes_for(size, ty)
        }
    }

    /// A chunk-backed volume holding (at least) the chunks `full` whole and the faces
    /// of `faces`: missing ones are read in parallel (a chunk wanted for its faces is
    /// read whole and cut down), after dropping chunks not wanted now, least recently
    /// wanted first, while the cache would exceed the budget. Refused before reading
    /// when the wanted chunks alone do not fit the budget.
    pub fn load(&mut self, full: &[usize], faces: &[usize]) -> Result<Volume> {
        let n = self.index.len();
        // 0: not wanted, 1: faces, 2: whole.
        let mut want = vec![0u8; n];
        for &c in faces {
            want[c] = 1;
        }
        for &c in full {
            want[c] = 2;
        }
        let need_bytes: u64 = (0..n)
            .filter(|&c| want[c] > 0)
            .map(|c| self.chunk_bytes(c, want[c] == 2))
            .sum();
        if need_bytes > self.budget {
            return Err(Error::Memory(format!(
                "{} chunks of {} ({} MiB) are needed for this colormap, more than the \
                 chunk budget of {} MiB",
                want.iter().filter(|&&w| w > 0).count(),
                self.source.describe(),
                need_bytes.div_ceil(1 << 20),
                self.budget >> 20
            )));
        }
        self.tick += 1;
        let tick = self.tick;
        let mut missing: Vec<(usize, bool)> = Vec::new();
        for (c, (&w, entry)) in want.iter().zip(self.cache.iter_mut()).enumerate() {
            match (w, entry) {
                (0, _) => {}
                (2, Some((h, t))) if h.is_full() => *t = tick,
                (1, Some((_, t))) => *t = tick,
                (w, _) => missing.push((c, w == 2)),
            }
        }
        // Room first: drop what this colormap does not want until the new chunks fit.
        let new_bytes: u64 = missing.iter().map(|&(c, f)| self.chunk_bytes(c, f)).sum();
        self.evict_to(self.budget.saturating_sub(new_bytes), tick);
        let src = self.source;
        let ix = &*self.index;
        let read: Vec<(usize, Held, u64)> = missing
            .par_iter()
            .map(|&(c, whole)| {
                let cc = ix.coords(c);
                let d = src.read_chunk(cc)?;
                let (_, size) = src.chunk_box(cc);
                if d.voxel_type() != ix.voxel_type || d.len() != size.iter().product::<usize>() {
                    return Err(Error::invalid(
                        "chunk",
                        format!(
                            "chunk {cc:?} of {}: {} {} samples, the array says {} {}",
                            src.describe(),
                            d.len(),
                            d.voxel_type(),
                            size.iter().product::<usize>(),
                            ix.voxel_type
                        ),
                    ));
                }
                let b = d.len() as u64 * ix.voxel_type.size() as u64;
                let held = if whole {
                    Held::Full(Arc::new(d))
                } else {
                    Held::Faces(Arc::new(Faces::of(&d, size)))
                };
                Ok((c, held, b))
            })
            .collect::<Result<_>>()?;
        if !read.is_empty() {
            self.generation += 1;
        }
        for (c, held, b) in read {
            self.counters.chunks_read += 1;
            self.counters.bytes_read += b;
            if let Some((old, _)) = &self.cache[c] {
                self.cached_bytes -= old.bytes();
            }
            self.cached_bytes += held.bytes();
            self.cache[c] = Some((held, tick));
        }
        let chunks = self
            .cache
            .iter()
            .map(|e| e.as_ref().map(|(h, _)| h.clone()))
            .collect();
        let resident = Arc::new(Resident::new(self.index.clone(), chunks)?);
        Volume::from_resident(resident, self.source.world_from_voxel())
    }

    /// Drops cached chunks not used at `tick`, oldest first, until at most `target`
    /// bytes are cached (or only this tick's chunks are left).
    fn evict_to(&mut self, target: u64, tick: u64) {
        if self.cached_bytes <= target {
            return;
        }
        let mut old: Vec<(u64, usize)> = self
            .cache
            .iter()
            .enumerate()
            .filter_map(|(c, e)| e.as_ref().filter(|(_, t)| *t != tick).map(|(_, t)| (*t, c)))
            .collect();
        old.sort_unstable();
        for (_, c) in old {
            if self.cached_bytes <= target {
                break;
            }
            if let Some((h, _)) = self.cache[c].take() {
                self.cached_bytes -= h.bytes();
                self.counters.evicted += 1;
                self.generation += 1;
            }
        }
    }

    /// Relevance, pyramid, bricks and atlas layout for `tf`, reading only the chunks
    /// they need (see the module doc). The bricks equal those of
    /// [`bricking::prepare`] on the whole volume in memory.
    pub fn prepare(
        &mut self,
        tf: &TransferFunction,
        opts: &BrickingOptions,
        pyramid_opts: PyramidOptions,
    ) -> Result<LazyPrepared> {
        let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
        let relevant = self.relevant_chunks(tf, opts.alpha_thres);
        // Relevant chunks whole; the upper neighbours their cells reach into by faces.
        let reach = self.with_neighbours(&relevant);
        let t = Instant::now();
        let first = self.load(&relevant, &reach)?;
        let mut load_ms = ms(t);
        let t = Instant::now();
        let g = self.generation;
        let complete = first
            .resident()
            .map_or(&[][..], Resident::complete)
            .to_vec();
        let kept = self.built.take().filter(|b| b.opts == pyramid_opts);
        // The previous pyramid differs from this snapshot's in the cells of the chunks
        // whose completeness changed: refreshed there while they are few. With none
        // (the same chunks held, or reads and drops that completed nothing) it is kept,
        // with its AMR cache.
        let changed = kept
            .as_ref()
            .filter(|b| b.generation != g)
            .map(|b| changed_chunks(&self.index, &b.complete, &complete));
        let pyramid_reused = kept.is_some() && changed.as_ref().is_none_or(Vec::is_empty);
        let cells = self
            .index
            .dims
            .iter()
            .map(|&n| n.saturating_sub(1) as f64)
            .product::<f64>();
        let refresh = changed.filter(|c| {
            c.iter().map(|b| b.volume() as f64).sum::<f64>() <= REFRESH_MAX_FRACTION * cells
        });
        let pyramid_refreshed = refresh.as_ref().map_or(0, Vec::len);
        let mut built = match (kept, refresh) {
            (Some(b), _) if pyramid_reused => Built {
                generation: g,
                complete,
                ..b
            },
            (Some(mut b), Some(changed)) => {
                // Without other holders (the caller dropped the last result's), in place.
                let pyramid = Arc::make_mut(&mut b.pyramid);
                for cells in &changed {
                    pyramid.refresh(&first, cells);
                }
                // The hierarchy was clustered on the old entries: dropped, to be safe.
                // (Keeping it looks exact too: a changed chunk was irrelevant under the
                // colormap of the snapshot where it was incomplete, so a subtree whose
                // codes kept their relevance keeps its tags. On sparse-tubes the edits
                // that kept it were no faster, ~10 ms either way.)
                Built {
                    generation: g,
                    complete,
                    amr: AmrCache::new(),
                    ..b
                }
            }
            (old, _) => {
                // Dropped before its successor is built: two need not fit at once.
                drop(old);
                Built {
                    generation: g,
                    complete,
                    opts: pyramid_opts,
                    pyramid: Arc::new(Pyramid::build(&first, pyramid_opts, &|_, _| {})?),
                    amr: AmrCache::new(),
                }
            }
        };
        let pyramid_ms = ms(t);
        let pyramid = built.pyramid.clone();
        // The cache has seen this pyramid only (a new pyramid gets a new cache); after a
        // failed preparation neither is kept.
        let prepared = bricking::prepare_cached(&first, &pyramid, tf, opts, &mut built.amr)?;
        self.built = Some(built);
        drop(first);
        // The bricks' samples with a one-sample halo: whole chunks, or only faces
        // where a brick's box meets a chunk in one of its boundary planes.
        let n = self.index.len();
        let mut want = vec![0u8; n];
        for &c in &reach {
            want[c] = 1;
        }
        for &c in &relevant {
            want[c] = 2;
        }
        let ix = self.index.clone();
        let dims = ix.dims;
        for b in &prepared.tree.bricks {
            let lo: [usize; 3] =
                std::array::from_fn(|a| (b.cells.lo[a] as usize).saturating_sub(1));
            let hi: [usize; 3] =
                std::array::from_fn(|a| (b.cells.hi[a] as usize + 1).min(dims[a] - 1));
            let ch = ix.chunk;
            for z in lo[2] / ch[2]..=hi[2] / ch[2] {
                for y in lo[1] / ch[1]..=hi[1] / ch[1] {
                    for x in lo[0] / ch[0]..=hi[0] / ch[0] {
                        let d = [x, y, z];
                        let (clo, size) = self.source.chunk_box(d);
                        let on_face = (0..3).any(|a| {
                            let l = lo[a].max(clo[a]) - clo[a];
                            let h = hi[a].min(clo[a] + size[a] - 1) - clo[a];
                            l == h && (l == 0 || l == size[a] - 1)
                        });
                        let c = ix.linear(d);
                        want[c] = want[c].max(if on_face { 1 } else { 2 });
                    }
                }
            }
        }
        let full: Vec<usize> = (0..n).filter(|&c| want[c] == 2).collect();
        let faces: Vec<usize> = (0..n).filter(|&c| want[c] == 1).collect();
        let t = Instant::now();
        let volume = self.load(&full, &faces)?;
        load_ms += ms(t);
        let needed = full.len() + faces.len();
        Ok(LazyPrepared {
            volume,
            pyramid,
            pyramid_reused,
            pyramid_refreshed,
            prepared,
            relevant_chunks: relevant.len(),
            needed_chunks: needed,
            faces_chunks: faces.len(),
            load_ms,
            pyramid_ms,
        })
    }
}

/// Reads every chunk of `source` into one in-memory [`Volume`] (small chunked sources,
/// and the reference the lazy path is compared with). Checks the memory gate first.
pub fn read_whole(source: &dyn ChunkSource) -> Result<Volume> {
    let dims = source.dims();
    let count = super::volume::validate_dims(dims)?;
    let ty = source.voxel_type();
    super::budget::Estimate::default()
        .with("samples", count.saturating_mul(ty.size() as u64))
        .and(super::budget::planned(dims))
        .check(&format!("reading {}", source.describe()))?;
    let n = count as usize;
    let mut data = match ty {
        VoxelType::U8 => VoxelData::U8(super::budget::try_vec(n, 0, "samples")?),
        VoxelType::U16 => VoxelData::U16(super::budget::try_vec(n, 0, "samples")?),
        VoxelType::F32 => VoxelData::F32(super::budget::try_vec(n, 0.0, "samples")?),
    };
    let grid = source.chunk_grid();
    for z in 0..grid[2] {
        for y in 0..grid[1] {
            for x in 0..grid[0] {
                let (lo, size) = source.chunk_box([x, y, z]);
                let c = source.read_chunk([x, y, z])?;
                fn put<T: Copy>(
                    dst: &mut [T],
                    src: &[T],
                    dims: [usize; 3],
                    lo: [usize; 3],
                    size: [usize; 3],
                ) -> bool {
                    if src.len() != size.iter().product::<usize>() {
                        return false;
                    }
                    for k in 0..size[2] {
                        for j in 0..size[1] {
                            let d = lo[0] + dims[0] * (lo[1] + j + dims[1] * (lo[2] + k));
                            let s = size[0] * (j + size[1] * k);
                            dst[d..d + size[0]].copy_from_slice(&src[s..s + size[0]]);
                        }
                    }
                    true
                }
                let ok = match (&mut data, &c) {
                    (VoxelData::U8(d), VoxelData::U8(s)) => put(d, s, dims, lo, size),
                    (VoxelData::U16(d), VoxelData::U16(s)) => put(d, s, dims, lo, size),
                    (VoxelData::F32(d), VoxelData::F32(s)) => put(d, s, dims, lo, size),
                    _ => false,
                };
                if !ok {
                    return Err(Error::invalid(
                        "chunk",
                        format!(
                            "chunk {:?} of {}: {} {} samples for a box of {size:?} {ty}",
                            [x, y, z],
                            source.describe(),
                            c.len(),
                            c.voxel_type()
                        ),
                    ));
                }
            }
        }
    }
    let mut v = Volume::new(dims, [1.0; 3], data)?;
    v.set_world_from_voxel(source.world_from_voxel())?;
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::chunked::VolumeChunks;
    use crate::core::transfer::{ControlPoint, TransferFunction};

    /// A mostly dark u16 volume with a few bright blobs and noise.
    fn sparse_volume(dims: [usize; 3], seed: u64) -> Volume {
        let mut rng = crate::core::test_rng::Lcg::new(seed);
        let mut rnd = move || rng.bits() as u32;
        let centres: Vec<[f32; 3]> = (0..4)
            .map(|_| std::array::from_fn(|a| (rnd() % dims[a] as u32) as f32))
            .collect();
        let mut data = Vec::with_capacity(dims.iter().product());
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    let p = [x as f32, y as f32, z as f32];
                    let mut v = (rnd() % 300) as f32;
                    for c in &centres {
                        let d2: f32 = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum();
                        v = v.max(4000.0 * (-d2 / 6.0).exp());
                    }
                    data.push(v as u16);
                }
            }
        }
        Volume::new(dims, [1.0, 1.0, 1.5], VoxelData::U16(data)).unwrap()
    }

    /// Visible windows of a colormap edit sequence: new chunks, repeats (the third of
    /// the same reads nothing new), a narrower window inside one before.
    const WINDOWS: [(f32, f32); 8] = [
        (2500.0, 3500.0),
        (600.0, 1500.0),
        (3000.0, 3900.0),
        (250.0, 400.0),
        (250.0, 400.0),
        (250.0, 400.0),
        (300.0, 380.0),
        (2500.0, 3500.0),
    ];

    /// The pyramid of the snapshot `lazy.prepare(tf, ..)` starts from: its first load
    /// (the relevant chunks whole, their reach by faces) run on a twin holding the same
    /// chunks under the same budget, so that it reads and drops alike.
    fn first_snapshot_pyramid(
        lazy: &LazyVolume,
        tf: &TransferFunction,
        alpha_thres: f32,
        popts: PyramidOptions,
    ) -> Pyramid {
        let mut twin = LazyVolume {
            source: lazy.source,
            index: lazy.index.clone(),
            cache: lazy.cache.clone(),
            cached_bytes: lazy.cached_bytes,
            tick: lazy.tick,
            budget: lazy.budget,
            counters: lazy.counters,
            generation: lazy.generation,
            built: None,
        };
        let relevant = twin.relevant_chunks(tf, alpha_thres);
        let reach = twin.with_neighbours(&relevant);
        let snapshot = twin.load(&relevant, &reach).unwrap();
        Pyramid::build(&snapshot, popts, &|_, _| {}).unwrap()
    }

    fn assert_same_levels(a: &Pyramid, b: &Pyramid, what: &str) {
        for (l, (a, b)) in a.levels.iter().zip(&b.levels).enumerate() {
            assert!(a.minmax == b.minmax, "{what}: level {l} differs");
        }
    }

    fn tf(lo: f32, hi: f32) -> TransferFunction {
        TransferFunction::from_points(
            &[
                ControlPoint {
                    value: 0.0,
                    rgba: [0.0; 4],
                },
                ControlPoint {
                    value: lo,
                    rgba: [0.2, 0.3, 0.9, 0.0],
                },
                ControlPoint {
                    value: hi,
                    rgba: [1.0, 0.9, 0.2, 0.8],
                },
                ControlPoint {
                    value: 4000.0,
                    rgba: [1.0, 1.0, 1.0, 0.9],
                },
            ],
            1024,
        )
        .unwrap()
    }

    fn texels(v: &Volume, p: &Prepared) -> Vec<Vec<u8>> {
        let dims = v.dims();
        p.tree
            .bricks
            .iter()
            .map(|b| {
                let lo: [usize; 3] =
                    std::array::from_fn(|a| (b.cells.lo[a] as usize).saturating_sub(1));
                let hi: [usize; 3] =
                    std::array::from_fn(|a| (b.cells.hi[a] as usize + 1).min(dims[a] - 1));
                let size: [usize; 3] = std::array::from_fn(|a| hi[a] - lo[a] + 1);
                let mut out = vec![0u8; size.iter().product::<usize>() * 2];
                v.write_texels(lo, size, &mut out);
                out
            })
            .collect()
    }

    #[test]
    fn lazy_bricks_and_texels_equal_the_in_memory_path_across_colormap_edits() {
        let u = sparse_volume([37, 29, 23], 5);
        // The same samples as f32 (quantised pyramid codes, normalised texels).
        let VoxelData::U16(d) = u.data() else {
            panic!()
        };
        let f = Volume::new(
            u.dims(),
            u.spacing(),
            VoxelData::F32(d.iter().map(|&x| x as f32 * 1.03 - 7.0).collect()),
        )
        .unwrap();
        let mut refreshed = 0;
        for (v, chunk) in [
            (&u, [8, 8, 8]),
            (&u, [7, 5, 6]),
            (&u, [16, 29, 4]),
            (&f, [7, 5, 6]),
        ] {
            let mut partial = false;
            let src = VolumeChunks::new(v, chunk, format!("lazy{chunk:?}"));
            let ix = Arc::new(ChunkIndex::build(&src, &|_, _| {}).unwrap());
            let mut lazy = LazyVolume::new(&src, ix.clone(), u64::MAX).unwrap();
            let opts = BrickingOptions::default();
            let popts = PyramidOptions {
                min_extent: 2,
                ..Default::default()
            };
            let pyr = Pyramid::build(v, popts, &|_, _| {}).unwrap();
            let mut read_before = 0;
            let mut reused = Vec::new();
            // The repeats and the narrower window read nothing new: the loader keeps
            // its pyramid and clusters through its AMR cache.
            for (lo, hi) in WINDOWS {
                let t = tf(lo, hi);
                let want = bricking::prepare(v, &pyr, &t, &opts).unwrap();
                let got = lazy.prepare(&t, &opts, popts).unwrap();
                assert_eq!(
                    got.prepared.tree.bricks, want.tree.bricks,
                    "{chunk:?} {lo}..{hi}, pyramid kept: {}",
                    got.pyramid_reused
                );
                reused.push(got.pyramid_reused);
                refreshed += got.pyramid_refreshed;
                assert!(!want.tree.bricks.is_empty());
                assert_eq!(texels(&got.volume, &got.prepared), texels(v, &want));
                let res = got.volume.resident().unwrap();
                assert_eq!(res.misses(), 0, "a sample of an absent chunk was read");
                partial |= res.resident_count() < ix.len();
                // Chunks read ⊆ chunks whose range is relevant, their neighbours and
                // the bricks' chunks; at least the relevant ones.
                assert!(got.relevant_chunks > 0);
                assert!(got.needed_chunks >= got.relevant_chunks);
                assert!(res.resident_count() + res.faces_count() >= got.needed_chunks);
                let c = lazy.counters();
                assert!(c.chunks_read >= read_before);
                read_before = c.chunks_read;
                // Same coverage statistics as in memory.
                let rel = Relevance::new(&t, &got.pyramid, v.spacing(), opts.alpha_thres);
                let rel0 = Relevance::new(&t, &pyr, v.spacing(), opts.alpha_thres);
                let a = bricking::coverage(&got.pyramid, &got.volume, &rel, &got.prepared.tree);
                let b = bricking::coverage(&pyr, v, &rel0, &want.tree);
                assert_eq!(
                    (a.relevant_cells, a.covered_cells),
                    (b.relevant_cells, b.covered_cells)
                );
            }
            assert!(partial, "{chunk:?}: every colormap read the whole volume");
            // Kept when no chunk's completeness changed since it was built, and so at the
            // third of the same colormap (the second's bricks read nothing new); never
            // after the first two, which read chunks.
            assert!(reused[5], "{chunk:?}: {reused:?}");
            assert!(!reused[0] && !reused[1], "{chunk:?}: {reused:?}");
            // With no budget nothing is dropped: a chunk is read at most twice (for
            // its faces, then whole).
            assert!(lazy.counters().chunks_read <= 2 * ix.len() as u64);
            assert_eq!(lazy.counters().evicted, 0);
        }
        // Edits that read chunks refreshed the pyramid where their completeness changed
        // (on the small chunk grids, too many changed: built anew).
        assert!(refreshed > 0, "the pyramid was never refreshed");
    }

    #[test]
    fn lazy_ray_cast_pixels_equal_the_in_memory_ones() {
        use crate::core::raycast::render::{Mode, RenderOptions, Scene};
        use crate::core::raycast::skip::Occupancy;
        use crate::core::{Camera, Orbit};
        let v = sparse_volume([33, 30, 27], 11);
        let src = VolumeChunks::new(&v, [6, 7, 5], "pixels");
        let ix = Arc::new(ChunkIndex::build(&src, &|_, _| {}).unwrap());
        let mut lazy = LazyVolume::new(&src, ix.clone(), u64::MAX).unwrap();
        let opts = BrickingOptions::default();
        let popts = PyramidOptions::default();
        let t = tf(2500.0, 3500.0);
        let got = lazy.prepare(&t, &opts, popts).unwrap();
        let res = got.volume.resident().unwrap();
        assert!(res.resident_count() < ix.len());
        let cam = Camera::orbit(v.world_bounds(), Orbit::parse("30,20,1.6").unwrap(), 1.0);
        let ro = RenderOptions {
            mode: Mode::Standard,
            min_transparency: 0.0,
            ..RenderOptions::default()
        };
        let occ = Occupancy::from_bricks(&got.prepared.tree.bricks, v.cell_dims(), 1);
        let render = |vol: &Volume| {
            Scene::new(vol, &t, cam, 40, 36)
                .with_skip(&occ)
                .render(&ro, None)
                .unwrap()
                .image
                .pixels
        };
        let (a, b) = (render(&got.volume), render(&v));
        assert_eq!(a, b);
        assert!(
            b.iter().any(|p| p[3] > 0.05),
            "an empty picture proves nothing"
        );
        assert_eq!(res.misses(), 0);
    }

    #[test]
    fn chunks_read_lie_in_the_relevant_ones_and_their_reach() {
        let v = sparse_volume([40, 40, 40], 9);
        let src = VolumeChunks::new(&v, [8, 8, 8], "reach");
        let ix = Arc::new(ChunkIndex::build(&src, &|_, _| {}).unwrap());
        let mut lazy = LazyVolume::new(&src, ix.clone(), u64::MAX).unwrap();
        let t = tf(3000.0, 3900.0);
        let opts = BrickingOptions::default();
        let got = lazy.prepare(&t, &opts, PyramidOptions::default()).unwrap();
        let relevant = lazy.relevant_chunks(&t, opts.alpha_thres);
        // Relevant chunks are exactly those holding a relevant cell (brute force).
        let cells = crate::core::datasets::relevant_cells(&v, &t, opts.alpha_thres);
        let cd = v.cell_dims();
        let mut want = vec![false; ix.len()];
        for (n, &r) in cells.iter().enumerate() {
            if r {
                let (i, j, k) = (n % cd[0], n / cd[0] % cd[1], n / (cd[0] * cd[1]));
                want[ix.linear([i / 8, j / 8, k / 8])] = true;
            }
        }
        let want: Vec<usize> = (0..ix.len()).filter(|&c| want[c]).collect();
        assert_eq!(relevant, want);
        // What was read is exactly: the relevant chunks, the upper neighbours their
        // cells reach into, and the chunks holding the bricks' samples (± 1).
        let res = got.volume.resident().unwrap();
        let mut expect = vec![false; ix.len()];
        for &r in &relevant {
            let e = ix.coords(r);
            for o in 0..8usize {
                let u: [usize; 3] = std::array::from_fn(|a| e[a] + (o >> a & 1));
                if (0..3).all(|a| u[a] < ix.grid[a]) {
                    expect[ix.linear(u)] = true;
                }
            }
        }
        for b in &got.prepared.tree.bricks {
            for z in b.cells.lo[2].saturating_sub(1)..=(b.cells.hi[2] + 1).min(39) {
                for y in b.cells.lo[1].saturating_sub(1)..=(b.cells.hi[1] + 1).min(39) {
                    for x in b.cells.lo[0].saturating_sub(1)..=(b.cells.hi[0] + 1).min(39) {
                        expect[ix.linear([x as usize / 8, y as usize / 8, z as usize / 8])] = true;
                    }
                }
            }
        }
        let read: Vec<bool> = (0..ix.len()).map(|c| res.held(c).is_some()).collect();
        assert_eq!(read, expect);
        assert_eq!(
            lazy.counters().chunks_read as usize,
            res.resident_count() + res.faces_count()
        );
        // Whole chunks are relevant ones or ones a brick enters beyond a face; the
        // merely neighbouring ones keep only their faces.
        assert!(res.faces_count() > 0);
        for &r in &relevant {
            assert!(res.is_resident(r));
        }
        assert!(
            res.resident_count() < ix.len() / 2,
            "{} of {}",
            res.resident_count(),
            ix.len()
        );
    }

    /// Under a budget that other reads push a colormap's chunks out of, preparing it
    /// again reads them again and clusters on its snapshot's pyramid (kept, refreshed or
    /// built: compared with one built on a twin's snapshot) with the in-memory bricks;
    /// with nothing dropped in between, the pyramid is kept.
    #[test]
    fn evicting_edits_cluster_on_their_snapshot_and_keep_the_bricks_exact() {
        let v = sparse_volume([37, 29, 23], 11);
        let src = VolumeChunks::new(&v, [6, 6, 6], "evict");
        let ix = Arc::new(ChunkIndex::build(&src, &|_, _| {}).unwrap());
        let opts = BrickingOptions::default();
        let popts = PyramidOptions {
            min_extent: 2,
            ..Default::default()
        };
        let pyr = Pyramid::build(&v, popts, &|_, _| {}).unwrap();
        let t = tf(2500.0, 3500.0);
        let want = bricking::prepare(&v, &pyr, &t, &opts).unwrap();
        assert!(!want.tree.bricks.is_empty());
        let mut alone = LazyVolume::new(&src, ix.clone(), u64::MAX).unwrap();
        alone.prepare(&t, &opts, popts).unwrap();
        let budget = alone.cached_bytes();
        let mut lazy = LazyVolume::new(&src, ix.clone(), budget).unwrap();
        let check = |lazy: &mut LazyVolume, what: &str| {
            let snapshot = first_snapshot_pyramid(lazy, &t, opts.alpha_thres, popts);
            let got = lazy.prepare(&t, &opts, popts).unwrap();
            assert_eq!(got.prepared.tree.bricks, want.tree.bricks, "{what}");
            assert_same_levels(&got.pyramid, &snapshot, what);
            got.pyramid_reused
        };
        assert!(!check(&mut lazy, "first"));
        check(&mut lazy, "second");
        assert!(check(&mut lazy, "third, nothing read or dropped since"));
        // Chunks this colormap does not need, as many as fit: its own are dropped.
        let held: Vec<usize> = alone
            .cache
            .iter()
            .enumerate()
            .filter(|(_, e)| e.is_some())
            .map(|(c, _)| c)
            .collect();
        let others: Vec<usize> = (0..ix.len()).filter(|c| !held.contains(c)).collect();
        let room = (budget / lazy.chunk_bytes(others[0], true)) as usize;
        lazy.load(&others[..room.min(others.len())], &[]).unwrap();
        assert!(lazy.counters().evicted > 0, "nothing was dropped");
        let read = lazy.counters().chunks_read;
        check(&mut lazy, "after the drop");
        assert!(
            lazy.counters().chunks_read > read,
            "the dropped chunks were not read again"
        );
    }

    /// Snapshots of random chunk sets, each after the one before: the previous
    /// snapshot's pyramid refreshed over the chunks whose completeness changed equals
    /// the pyramid built on the new snapshot.
    #[test]
    fn a_pyramid_refreshed_over_changed_chunks_equals_a_fresh_build() {
        let v = sparse_volume([37, 29, 23], 8);
        let mut rng = crate::core::test_rng::Lcg::new(9);
        let mut next = move |n: usize| rng.below(n);
        for chunk in [[8, 8, 8], [7, 5, 6]] {
            let src = VolumeChunks::new(&v, chunk, format!("refresh{chunk:?}"));
            let ix = Arc::new(ChunkIndex::build(&src, &|_, _| {}).unwrap());
            let popts = PyramidOptions {
                min_extent: 2,
                ..Default::default()
            };
            let mut lazy = LazyVolume::new(&src, ix.clone(), u64::MAX).unwrap();
            let first = lazy.load(&[], &[]).unwrap();
            let mut pyramid = Pyramid::build(&first, popts, &|_, _| {}).unwrap();
            let mut before = first.resident().unwrap().complete().to_vec();
            let mut refreshed = 0;
            for round in 0..10 {
                // A fresh loader each round, so that chunks are dropped as well as read.
                let mut lazy = LazyVolume::new(&src, ix.clone(), u64::MAX).unwrap();
                let full: Vec<usize> = (0..ix.len()).filter(|_| next(3) == 0).collect();
                let faces: Vec<usize> = (0..ix.len()).filter(|_| next(4) == 0).collect();
                let snap = lazy.load(&full, &faces).unwrap();
                let after = snap.resident().unwrap().complete().to_vec();
                let changed = changed_chunks(&ix, &before, &after);
                refreshed += changed.len();
                for cells in &changed {
                    pyramid.refresh(&snap, cells);
                }
                let fresh = Pyramid::build(&snap, popts, &|_, _| {}).unwrap();
                for (l, (a, b)) in pyramid.levels.iter().zip(&fresh.levels).enumerate() {
                    assert!(a.minmax == b.minmax, "{chunk:?} round {round} level {l}");
                }
                before = after;
            }
            assert!(refreshed > 0, "{chunk:?}: no chunk changed");
        }
    }

    /// Across colormap edits the pyramid `prepare` clusters on (kept, refreshed or
    /// built) equals the one built on its snapshot: the chunks held before the edit,
    /// its relevant ones whole and their neighbours' faces. (Bricks alone do not show a
    /// stale pyramid here: on these small grids they came out equal without a refresh.)
    #[test]
    fn prepare_clusters_on_the_pyramid_of_its_snapshot() {
        let v = sparse_volume([37, 29, 23], 5);
        let opts = BrickingOptions::default();
        let popts = PyramidOptions {
            min_extent: 2,
            ..Default::default()
        };
        let mut refreshed = 0;
        for chunk in [[8, 8, 8], [7, 5, 6]] {
            let src = VolumeChunks::new(&v, chunk, format!("snapshot{chunk:?}"));
            let ix = Arc::new(ChunkIndex::build(&src, &|_, _| {}).unwrap());
            let mut lazy = LazyVolume::new(&src, ix.clone(), u64::MAX).unwrap();
            for (lo, hi) in WINDOWS {
                let t = tf(lo, hi);
                let want = first_snapshot_pyramid(&lazy, &t, opts.alpha_thres, popts);
                let got = lazy.prepare(&t, &opts, popts).unwrap();
                refreshed += got.pyramid_refreshed;
                assert_same_levels(&got.pyramid, &want, &format!("{chunk:?} {lo}..{hi}"));
            }
        }
        assert!(refreshed > 0, "the pyramid was never refreshed");
    }

    #[test]
    fn a_tight_budget_drops_old_chunks_and_refuses_what_cannot_fit() {
        let v = sparse_volume([40, 40, 40], 2);
        let src = VolumeChunks::new(&v, [8, 8, 8], "budget");
        let ix = Arc::new(ChunkIndex::build(&src, &|_, _| {}).unwrap());
        let chunk_bytes = 8 * 8 * 8 * 2;
        let mut lazy = LazyVolume::new(&src, ix.clone(), 30 * chunk_bytes).unwrap();
        let a: Vec<usize> = (0..20).collect();
        let b: Vec<usize> = (20..40).collect();
        let va = lazy.load(&a, &[]).unwrap();
        assert_eq!(lazy.counters().chunks_read, 20);
        drop(va);
        let vb = lazy.load(&b, &[]).unwrap();
        // 20 new chunks needed room: 10 of the old ones went, oldest first.
        assert_eq!(lazy.counters().chunks_read, 40);
        assert_eq!(lazy.counters().evicted, 10);
        assert!(lazy.cached_bytes() <= 30 * chunk_bytes);
        let res = vb.resident().unwrap();
        assert!(b.iter().all(|&c| res.is_resident(c)));
        // Samples of every needed chunk are right.
        for &c in &b {
            let (lo, _) = src.chunk_box(ix.coords(c));
            assert_eq!(vb.value(lo[0], lo[1], lo[2]), v.value(lo[0], lo[1], lo[2]));
        }
        // Re-needing the kept half of `a` reads nothing.
        let kept: Vec<usize> = (10..20).collect();
        lazy.load(&kept, &[]).unwrap();
        assert_eq!(lazy.counters().chunks_read, 40);
        let all: Vec<usize> = (0..31).collect();
        let e = lazy.load(&all, &[]).expect_err("over budget");
        assert!(e.to_string().contains("chunk budget"), "{e}");
    }
}
