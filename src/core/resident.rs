//! The samples of a chunked volume that are in memory: some chunks of a
//! [`ChunkSource`](super::chunked::ChunkSource), each held whole, the others absent.
//!
//! A [`Resident`] is an immutable snapshot (the lazy loader builds a new one when a
//! colormap needs other chunks), so reads take no lock. It answers what a [`Volume`]'s
//! readers ask — a sample, a row of samples, GPU texels, the ranges of pyramid cells —
//! and the pyramid's rule for cells it cannot see is exact for relevance:
//!
//! A chunk `D` is *complete* when every chunk holding samples of `D`'s cells is resident
//! (D and its upper neighbours). Cells of a complete chunk get the range of their
//! samples; cells of any other chunk get `D`'s cell range from the [`ChunkIndex`], which
//! contains their true range. The loader makes every chunk with a relevant cell range
//! complete, so a cell of an incomplete chunk is irrelevant under the colormap, and so
//! is `D`'s whole range: every relevance tag (at every pyramid level, as a level's range
//! is the union of its cells') equals the one the whole volume in memory gives.
//!
//! Reading a sample of an absent chunk is a loader bug, not a user error: it returns
//! the chunk's smallest value and is counted ([`Resident::misses`]); the tests assert
//! that it never happens on the lazy paths.
//!
//! [`Volume`]: super::Volume

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use super::brick::CellBox;
use super::chunkindex::ChunkIndex;
use super::error::{Error, Result};
use super::pyramid::{Codec, for_each_layer};
use super::volume::{VoxelData, VoxelType};

/// Some chunks of a chunked volume, held in memory.
#[derive(Debug)]
pub struct Resident {
    index: Arc<ChunkIndex>,
    chunks: Vec<Option<Held>>,
    complete: Vec<bool>,
    misses: AtomicU64,
}

/// How much of a chunk is held.
#[derive(Clone, Debug)]
pub enum Held {
    /// Every sample.
    Full(Arc<VoxelData>),
    /// Only the six boundary planes: what the cells of a neighbouring chunk, and the
    /// border samples of a brick ending at the chunk's face, read (a few % of a chunk).
    Faces(Arc<Faces>),
}

impl Held {
    /// Bytes held.
    pub fn bytes(&self) -> u64 {
        match self {
            Held::Full(d) => d.len() as u64 * d.voxel_type().size() as u64,
            Held::Faces(f) => f
                .planes
                .iter()
                .map(|p| p.len() as u64 * p.voxel_type().size() as u64)
                .sum(),
        }
    }

    /// True for a whole chunk.
    pub fn is_full(&self) -> bool {
        matches!(self, Held::Full(_))
    }
}

/// The six boundary planes of a chunk of `size` samples: x = 0, x = last (y fastest,
/// then z), y = 0, y = last (x, then z), z = 0, z = last (x, then y).
#[derive(Debug)]
pub struct Faces {
    size: [usize; 3],
    planes: [VoxelData; 6],
}

impl Faces {
    /// The faces of a chunk's samples (`data`, x fastest, `size` samples per axis).
    pub fn of(data: &VoxelData, size: [usize; 3]) -> Faces {
        fn go<T: Copy>(v: &[T], s: [usize; 3], wrap: fn(Vec<T>) -> VoxelData) -> [VoxelData; 6] {
            let at = |x: usize, y: usize, z: usize| v[x + s[0] * (y + s[1] * z)];
            let (lx, ly, lz) = (s[0] - 1, s[1] - 1, s[2] - 1);
            let px = |x: usize| {
                let mut o = Vec::with_capacity(s[1] * s[2]);
                for z in 0..s[2] {
                    for y in 0..s[1] {
                        o.push(at(x, y, z));
                    }
                }
                wrap(o)
            };
            let py = |y: usize| {
                let mut o = Vec::with_capacity(s[0] * s[2]);
                for z in 0..s[2] {
                    let r = s[0] * (y + s[1] * z);
                    o.extend_from_slice(&v[r..r + s[0]]);
                }
                wrap(o)
            };
            let pz = |z: usize| {
                let r = s[0] * s[1] * z;
                wrap(v[r..r + s[0] * s[1]].to_vec())
            };
            [px(0), px(lx), py(0), py(ly), pz(0), pz(lz)]
        }
        let planes = match data {
            VoxelData::U8(v) => go(v, size, VoxelData::U8),
            VoxelData::U16(v) => go(v, size, VoxelData::U16),
            VoxelData::F32(v) => go(v, size, VoxelData::F32),
        };
        Faces { size, planes }
    }

    /// Bytes the faces of a chunk of `size` samples of `ty` take.
    pub fn bytes_for(size: [usize; 3], ty: VoxelType) -> u64 {
        let [x, y, z] = size.map(|n| n as u64);
        2 * (y * z + x * z + x * y) * ty.size() as u64
    }

    /// Sample at local (x, y, z) when it lies on a face.
    #[inline]
    fn get(&self, x: usize, y: usize, z: usize) -> Option<f32> {
        let s = self.size;
        let (p, n) = if z == 0 || z == s[2] - 1 {
            (4 + (z != 0) as usize, x + s[0] * y)
        } else if y == 0 || y == s[1] - 1 {
            (2 + (y != 0) as usize, x + s[0] * z)
        } else if x == 0 || x == s[0] - 1 {
            ((x != 0) as usize, y + s[1] * z)
        } else {
            return None;
        };
        Some(match &self.planes[p] {
            VoxelData::U8(v) => v[n] as f32,
            VoxelData::U16(v) => v[n] as f32,
            VoxelData::F32(v) => v[n],
        })
    }

    /// Local samples `x .. x + n` of row (y, z), when the whole row lies on a face.
    #[inline]
    fn row(&self, x: usize, y: usize, z: usize, n: usize) -> Option<Seg<'_>> {
        let s = self.size;
        let (p, start) = if z == 0 || z == s[2] - 1 {
            (4 + (z != 0) as usize, x + s[0] * y)
        } else if y == 0 || y == s[1] - 1 {
            (2 + (y != 0) as usize, x + s[0] * z)
        } else {
            return None;
        };
        Some(slice(&self.planes[p], start, n))
    }
}

/// Samples `s .. s + n` of `d` as a segment.
#[inline]
fn slice(d: &VoxelData, s: usize, n: usize) -> Seg<'_> {
    match d {
        VoxelData::U8(v) => Seg::U8(&v[s..s + n]),
        VoxelData::U16(v) => Seg::U16(&v[s..s + n]),
        VoxelData::F32(v) => Seg::F32(&v[s..s + n]),
    }
}

/// A run of samples of one row inside one chunk.
enum Seg<'a> {
    U8(&'a [u8]),
    U16(&'a [u16]),
    F32(&'a [f32]),
    /// Samples of an absent chunk: `len` times the fill value.
    Absent(usize, f32),
}

impl Seg<'_> {
    /// Calls `f(q, value)` for each sample `q` of the segment, in data units.
    #[inline]
    fn each(&self, mut f: impl FnMut(usize, f32)) {
        match *self {
            Seg::U8(v) => v.iter().enumerate().for_each(|(q, &x)| f(q, x as f32)),
            Seg::U16(v) => v.iter().enumerate().for_each(|(q, &x)| f(q, x as f32)),
            Seg::F32(v) => v.iter().enumerate().for_each(|(q, &x)| f(q, x)),
            Seg::Absent(m, x) => (0..m).for_each(|q| f(q, x)),
        }
    }
}

impl Resident {
    /// The snapshot holding `chunks` (one entry per chunk of `index`, x fastest).
    /// Fails when the count, a chunk's sample count or its type disagrees with the index.
    pub fn new(index: Arc<ChunkIndex>, chunks: Vec<Option<Held>>) -> Result<Self> {
        if chunks.len() != index.len() {
            return Err(Error::invalid(
                "resident chunks",
                format!("{} entries for {} chunks", chunks.len(), index.len()),
            ));
        }
        for (i, c) in chunks.iter().enumerate() {
            let size = chunk_size(&index, index.coords(i));
            if let Some(Held::Faces(f)) = c
                && (f.size != size || f.planes.iter().any(|p| p.voxel_type() != index.voxel_type))
            {
                return Err(Error::invalid(
                    "chunk",
                    format!("faces of chunk {:?} do not match its box", index.coords(i)),
                ));
            }
            if let Some(Held::Full(d)) = c {
                let want: usize = size.iter().product();
                if d.len() != want || d.voxel_type() != index.voxel_type {
                    return Err(Error::invalid(
                        "chunk",
                        format!(
                            "chunk {:?}: {} {} samples, the array has {want} {} per chunk box",
                            index.coords(i),
                            d.len(),
                            d.voxel_type(),
                            index.voxel_type
                        ),
                    ));
                }
            }
        }
        let g = index.grid;
        let complete = (0..index.len())
            .map(|i| {
                let d = index.coords(i);
                // The chunk itself whole, its upper neighbours at least by their faces.
                chunks[i].as_ref().is_some_and(Held::is_full)
                    && (1..8usize).all(|o| {
                        let u: [usize; 3] = std::array::from_fn(|a| d[a] + (o >> a & 1));
                        (0..3).any(|a| u[a] >= g[a]) || chunks[index.linear(u)].is_some()
                    })
            })
            .collect();
        Ok(Resident {
            index,
            chunks,
            complete,
            misses: AtomicU64::new(0),
        })
    }

    /// Per chunk, whether it is complete (its cells get their samples' ranges).
    pub fn complete(&self) -> &[bool] {
        &self.complete
    }

    /// The chunk index this snapshot belongs to.
    pub fn index(&self) -> &ChunkIndex {
        &self.index
    }

    /// What is held of chunk `c` (linear index).
    pub fn held(&self, c: usize) -> Option<&Held> {
        self.chunks[c].as_ref()
    }

    /// True when chunk `c` (linear index) is in memory whole.
    pub fn is_resident(&self, c: usize) -> bool {
        self.chunks[c].as_ref().is_some_and(Held::is_full)
    }

    /// Number of chunks in memory whole.
    pub fn resident_count(&self) -> usize {
        self.chunks.iter().flatten().filter(|c| c.is_full()).count()
    }

    /// Number of chunks of which only the faces are held.
    pub fn faces_count(&self) -> usize {
        self.chunks
            .iter()
            .flatten()
            .filter(|c| !c.is_full())
            .count()
    }

    /// Bytes held (whole chunks and faces).
    pub fn resident_bytes(&self) -> u64 {
        self.chunks.iter().flatten().map(Held::bytes).sum()
    }

    /// Reads of samples in absent chunks so far (0 unless the loader has a bug).
    pub fn misses(&self) -> u64 {
        self.misses.load(Ordering::Relaxed)
    }

    /// The fill value of absent chunk `c`: the smallest value its cells span (the
    /// volume's minimum for a chunk without cells).
    fn fill(&self, c: usize) -> f32 {
        let m = self.index.cells[c][0];
        if m.is_finite() { m } else { self.index.range.0 }
    }

    /// Sample (i, j, k) in data units.
    #[inline]
    pub fn value(&self, i: usize, j: usize, k: usize) -> f32 {
        let ch = self.index.chunk;
        let c = [i / ch[0], j / ch[1], k / ch[2]];
        let ci = self.index.linear(c);
        let l = [i - c[0] * ch[0], j - c[1] * ch[1], k - c[2] * ch[2]];
        match &self.chunks[ci] {
            Some(Held::Full(d)) => {
                let size = chunk_size(&self.index, c);
                let n = l[0] + size[0] * (l[1] + size[1] * l[2]);
                match &**d {
                    VoxelData::U8(v) => v[n] as f32,
                    VoxelData::U16(v) => v[n] as f32,
                    VoxelData::F32(v) => v[n],
                }
            }
            held => {
                let on_face = match held {
                    Some(Held::Faces(f)) => f.get(l[0], l[1], l[2]),
                    _ => None,
                };
                on_face.unwrap_or_else(|| {
                    self.misses.fetch_add(1, Ordering::Relaxed);
                    self.fill(ci)
                })
            }
        }
    }

    /// Calls `f(x_offset, segment)` for the chunk-wise pieces of samples
    /// `x0 .. x0 + len` of row (y, z).
    #[inline]
    fn row(&self, x0: usize, y: usize, z: usize, len: usize, mut f: impl FnMut(usize, Seg)) {
        let ch = self.index.chunk;
        let (cy, cz) = (y / ch[1], z / ch[2]);
        let mut x = x0;
        while x < x0 + len {
            let cx = x / ch[0];
            let end = ((cx + 1) * ch[0]).min(x0 + len);
            let c = [cx, cy, cz];
            let ci = self.index.linear(c);
            let n = end - x;
            let l = [x - cx * ch[0], y - cy * ch[1], z - cz * ch[2]];
            let absent = |x: usize, n: usize, f: &mut dyn FnMut(usize, Seg)| {
                self.misses.fetch_add(n as u64, Ordering::Relaxed);
                f(x - x0, Seg::Absent(n, self.fill(ci)));
            };
            match &self.chunks[ci] {
                None => absent(x, n, &mut f),
                Some(Held::Full(d)) => {
                    let size = chunk_size(&self.index, c);
                    let s = l[0] + size[0] * (l[1] + size[1] * l[2]);
                    f(x - x0, slice(d, s, n));
                }
                Some(Held::Faces(fc)) => match fc.row(l[0], l[1], l[2], n) {
                    Some(seg) => f(x - x0, seg),
                    None => {
                        // Only the x faces of this row are held: sample by sample.
                        for (m, xx) in (x..end).enumerate() {
                            match fc.get(l[0] + m, l[1], l[2]) {
                                Some(v) => f(xx - x0, Seg::Absent(1, v)),
                                None => absent(xx, 1, &mut f),
                            }
                        }
                    }
                },
            }
            x = end;
        }
    }

    /// Samples `x0 ..= x1` of row (y, z) into `out` (resized, of the samples' type) for
    /// the finest cells `x0 .. x1` of rows `js` and layers `ks` (those that read this
    /// row): the samples of each chunk column where one of those cells' chunks is
    /// complete, which are resident. The others, read only by cells of incomplete
    /// chunks (whose tags are their chunk's fill, [`Resident::incomplete_runs`]), are
    /// left at 0 unread, so that a miss still means a loader bug.
    pub fn cells_row(
        &self,
        [x0, x1]: [usize; 2],
        [y, z]: [usize; 2],
        js: std::ops::Range<usize>,
        ks: std::ops::Range<usize>,
        out: &mut VoxelData,
    ) {
        let n = x1 - x0 + 1;
        match out {
            VoxelData::U8(v) => v.resize(n, 0),
            VoxelData::U16(v) => v.resize(n, 0),
            VoxelData::F32(v) => v.resize(n, 0.0),
        }
        if js.is_empty() || ks.is_empty() || x1 <= x0 {
            return;
        }
        let ix = &*self.index;
        let ch = ix.chunk;
        let cys = js.start / ch[1]..=(js.end - 1) / ch[1];
        let czs = ks.start / ch[2]..=(ks.end - 1) / ch[2];
        for cx in x0 / ch[0]..=(x1 - 1) / ch[0] {
            let needed = czs
                .clone()
                .any(|cz| cys.clone().any(|cy| self.complete[ix.linear([cx, cy, cz])]));
            if !needed {
                continue;
            }
            let a = (cx * ch[0]).max(x0);
            let b = ((cx + 1) * ch[0]).min(x1);
            self.row(a, y, z, b - a + 1, |off, seg| {
                let at = a - x0 + off;
                match (&mut *out, seg) {
                    (VoxelData::U8(o), Seg::U8(v)) => o[at..at + v.len()].copy_from_slice(v),
                    (VoxelData::U16(o), Seg::U16(v)) => o[at..at + v.len()].copy_from_slice(v),
                    (VoxelData::F32(o), Seg::F32(v)) => o[at..at + v.len()].copy_from_slice(v),
                    (VoxelData::U8(o), Seg::Absent(m, f)) => o[at..at + m].fill(f as u8),
                    (VoxelData::U16(o), Seg::Absent(m, f)) => o[at..at + m].fill(f as u16),
                    (VoxelData::F32(o), Seg::Absent(m, f)) => o[at..at + m].fill(f),
                    _ => unreachable!("a chunk holds samples of the volume's type"),
                }
            });
        }
    }

    /// Calls `f(a, b, codes)` for each run `a .. b` of the finest cells `x0 .. x1` of
    /// row `j`, layer `k` that lie in one incomplete chunk, with that chunk's fill codes
    /// (what [`Resident::cell_codes`] gives them).
    pub fn incomplete_runs(
        &self,
        codec: Codec,
        [x0, x1]: [usize; 2],
        [j, k]: [usize; 2],
        mut f: impl FnMut(usize, usize, [u16; 2]),
    ) {
        let ix = &*self.index;
        let ch = ix.chunk;
        let mut a = x0;
        while a < x1 {
            let cx = a / ch[0];
            let b = ((cx + 1) * ch[0]).min(x1);
            let c = ix.linear([cx, j / ch[1], k / ch[2]]);
            if !self.complete[c] {
                f(a, b, self.fill_codes(codec, c));
            }
            a = b;
        }
    }

    /// As [`super::Volume::write_texels`]: the samples of the box `lo .. lo + size` as
    /// GPU texels, float data normalised over `range`.
    pub fn write_texels(
        &self,
        lo: [usize; 3],
        size: [usize; 3],
        range: (f32, f32),
        out: &mut [u8],
    ) {
        let ts = self.index.voxel_type.texel_size();
        let (lo_v, hi_v) = range;
        let inv = if hi_v > lo_v {
            1.0 / (hi_v - lo_v)
        } else {
            0.0
        };
        let f32_texel = |s: f32| {
            let t = ((s - lo_v) * inv).clamp(0.0, 1.0);
            (t * 65535.0).round() as u16
        };
        let mut o = 0;
        for k in 0..size[2] {
            for j in 0..size[1] {
                let dst = &mut out[o..o + size[0] * ts];
                self.row(lo[0], lo[1] + j, lo[2] + k, size[0], |x, seg| {
                    let d = &mut dst[x * ts..];
                    match seg {
                        Seg::U8(v) => d[..v.len()].copy_from_slice(v),
                        Seg::U16(v) => {
                            for (d, s) in d.chunks_exact_mut(2).zip(v) {
                                d.copy_from_slice(&s.to_le_bytes());
                            }
                        }
                        Seg::F32(v) => {
                            for (d, &s) in d.chunks_exact_mut(2).zip(v) {
                                d.copy_from_slice(&f32_texel(s).to_le_bytes());
                            }
                        }
                        Seg::Absent(n, fill) => {
                            let t: Vec<u8> = match self.index.voxel_type {
                                VoxelType::U8 => vec![fill as u8],
                                VoxelType::U16 => (fill as u16).to_le_bytes().to_vec(),
                                VoxelType::F32 => f32_texel(fill).to_le_bytes().to_vec(),
                            };
                            for d in d.chunks_exact_mut(ts).take(n) {
                                d.copy_from_slice(&t);
                            }
                        }
                    }
                });
                o += size[0] * ts;
            }
        }
    }

    /// `[min, max]` of samples `lo ..= hi` (inclusive box), data units.
    fn sample_range(&self, lo: [usize; 3], hi: [usize; 3]) -> [f32; 2] {
        let mut r = [f32::INFINITY, f32::NEG_INFINITY];
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                self.row(lo[0], y, z, hi[0] - lo[0] + 1, |_, seg| {
                    seg.each(|_, x| r = [r[0].min(x), r[1].max(x)])
                });
            }
        }
        r
    }

    /// `[min, max]` codes of the cells of `region` at a pyramid level of `scale`, x
    /// fastest (see the module doc for the rule); `parallel`: over z-layers.
    pub fn cell_codes(
        &self,
        codec: Codec,
        scale: [u32; 3],
        region: &CellBox,
        parallel: bool,
    ) -> Vec<[u16; 2]> {
        let [sx, sy, _] = region.size().map(|n| n as usize);
        let layer = sx * sy;
        let mut out = vec![[0u16; 2]; region.volume() as usize];
        if layer == 0 {
            return out;
        }
        let s = scale.map(|v| v as usize);
        for_each_layer(&mut out, layer, parallel, |kk, dst| {
            self.layer_codes(codec, s, region, region.lo[2] as usize + kk, dst)
        });
        out
    }

    /// The code of an incomplete chunk `c`'s cells: its cell range from the index.
    #[inline]
    fn fill_codes(&self, codec: Codec, c: usize) -> [u16; 2] {
        codec.codes(self.index.voxel_type, self.index.cells[c])
    }

    /// The rule for one cell (i, j, k) of a level of `scale`: the union of the sample
    /// ranges of its finest cells in complete chunks and of the fills of the others.
    fn cell_rule(&self, codec: Codec, s: [usize; 3], [i, j, k]: [usize; 3]) -> [u16; 2] {
        let ix = &*self.index;
        let nc = ix.dims.map(|n| n - 1);
        let ch = ix.chunk;
        // Finest cells of this cell: f_lo .. f_hi per axis.
        let f_lo = [i * s[0], j * s[1], k * s[2]];
        let f_hi: [usize; 3] = std::array::from_fn(|a| (f_lo[a] + s[a]).min(nc[a]));
        let mut r = [f32::INFINITY, f32::NEG_INFINITY];
        let mut filled = [u16::MAX, 0];
        for dz in f_lo[2] / ch[2]..=(f_hi[2] - 1) / ch[2] {
            for dy in f_lo[1] / ch[1]..=(f_hi[1] - 1) / ch[1] {
                for dx in f_lo[0] / ch[0]..=(f_hi[0] - 1) / ch[0] {
                    let d = [dx, dy, dz];
                    let di = ix.linear(d);
                    if self.complete[di] {
                        // The part's cells span samples lo ..= hi.
                        let lo: [usize; 3] = std::array::from_fn(|a| f_lo[a].max(d[a] * ch[a]));
                        let hi: [usize; 3] =
                            std::array::from_fn(|a| f_hi[a].min((d[a] + 1) * ch[a]));
                        let part = self.sample_range(lo, hi);
                        r = [r[0].min(part[0]), r[1].max(part[1])];
                    } else {
                        let f = self.fill_codes(codec, di);
                        filled = [filled[0].min(f[0]), filled[1].max(f[1])];
                    }
                }
            }
        }
        let c = if r[0] <= r[1] {
            codec.codes(ix.voxel_type, r)
        } else {
            [u16::MAX, 0]
        };
        [c[0].min(filled[0]), c[1].max(filled[1])]
    }

    /// [`Resident::cell_codes`] of layer `k` of `region` at a level of `scale`, a row
    /// at a time. A cell whose finest cells lie in one chunk (every cell of the finest
    /// level, most of a coarser one when the scale divides the chunk shape) gets that
    /// chunk's fill if it is incomplete; runs of such cells in complete chunks read the
    /// sample rows of their windows once, folded per column and then per cell (the rule
    /// read each cell's window through a row lookup per sample row: most of a
    /// chunk-backed pyramid's build). Cells across chunk borders take
    /// [`Resident::cell_rule`].
    fn layer_codes(
        &self,
        codec: Codec,
        s: [usize; 3],
        region: &CellBox,
        k: usize,
        dst: &mut [[u16; 2]],
    ) {
        let ix = &*self.index;
        let nc = ix.dims.map(|n| n - 1);
        let ch = ix.chunk;
        // Finest cells f0 .. f1 of cell i along axis a, and whether one chunk holds them.
        let span = |a: usize, i: usize| (i * s[a], ((i + 1) * s[a]).min(nc[a]));
        let within = |a: usize, i: usize| {
            let (f0, f1) = span(a, i);
            f0 / ch[a] == (f1 - 1) / ch[a]
        };
        let [x0, x1] = [region.lo[0] as usize, region.hi[0] as usize];
        let width = span(0, x1 - 1).1 - x0 * s[0] + 1;
        let (mut lo, mut hi) = (vec![0f32; width], vec![0f32; width]);
        let (zs, z_within) = (span(2, k), within(2, k));
        for (jj, row) in dst.chunks_mut(x1 - x0).enumerate() {
            let j = region.lo[1] as usize + jj;
            if !(z_within && within(1, j)) {
                for (ii, d) in row.iter_mut().enumerate() {
                    *d = self.cell_rule(codec, s, [x0 + ii, j, k]);
                }
                continue;
            }
            let ys = span(1, j);
            let chunk = |i: usize| ix.linear([i * s[0] / ch[0], ys.0 / ch[1], zs.0 / ch[2]]);
            let mut a = x0;
            while a < x1 {
                if !within(0, a) {
                    row[a - x0] = self.cell_rule(codec, s, [a, j, k]);
                    a += 1;
                    continue;
                }
                let c = chunk(a);
                if !self.complete[c] {
                    let f = self.fill_codes(codec, c);
                    while a < x1 && within(0, a) && chunk(a) == c {
                        row[a - x0] = f;
                        a += 1;
                    }
                    continue;
                }
                // Cells a .. b, each inside a complete chunk: samples of their windows
                // (a complete chunk's upper neighbours are resident).
                let mut b = a;
                while b < x1 && within(0, b) && self.complete[chunk(b)] {
                    b += 1;
                }
                let xa = span(0, a).0;
                let n = span(0, b - 1).1 - xa + 1;
                lo[..n].fill(f32::INFINITY);
                hi[..n].fill(f32::NEG_INFINITY);
                for z in zs.0..=zs.1 {
                    for y in ys.0..=ys.1 {
                        self.row(xa, y, z, n, |off, seg| {
                            let (l, h) = (&mut lo[off..], &mut hi[off..]);
                            seg.each(|q, x| {
                                l[q] = l[q].min(x);
                                h[q] = h[q].max(x);
                            });
                        });
                    }
                }
                for (i, d) in (a..b).zip(&mut row[a - x0..b - x0]) {
                    let (f0, f1) = span(0, i);
                    let (l, h) = (&lo[f0 - xa..=f1 - xa], &hi[f0 - xa..=f1 - xa]);
                    let r = [
                        l.iter().copied().fold(f32::INFINITY, f32::min),
                        h.iter().copied().fold(f32::NEG_INFINITY, f32::max),
                    ];
                    *d = codec.codes(ix.voxel_type, r);
                }
                a = b;
            }
        }
    }
}

/// Samples per axis of chunk `c` (clipped to the volume).
#[inline]
fn chunk_size(ix: &ChunkIndex, c: [usize; 3]) -> [usize; 3] {
    std::array::from_fn(|a| ix.chunk[a].min(ix.dims[a] - c[a] * ix.chunk[a]))
}

impl super::raycast::field::Voxels for Resident {
    #[inline]
    fn get(&self, n: usize) -> f32 {
        let d = self.index.dims;
        let i = n % d[0];
        let j = (n / d[0]) % d[1];
        let k = n / (d[0] * d[1]);
        self.value(i, j, k)
    }
}

/// A snapshot of `source`'s chunks, each held whole, by faces or not at all as `rnd`
/// decides: what the tests of paths reading through incomplete chunks run on.
#[cfg(test)]
pub(crate) fn held_at_random(
    source: &dyn super::chunked::ChunkSource,
    rnd: &mut impl FnMut() -> f32,
) -> Resident {
    let index = Arc::new(ChunkIndex::build(source, &|_, _| {}).unwrap());
    let held = (0..index.len())
        .map(|c| {
            let (cc, r) = (index.coords(c), rnd());
            let d = source.read_chunk(cc).unwrap();
            (r < 0.75).then(|| match r < 0.5 {
                true => Held::Full(Arc::new(d)),
                false => Held::Faces(Arc::new(Faces::of(&d, source.chunk_box(cc).1))),
            })
        })
        .collect();
    Resident::new(index, held).unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::chunked::VolumeChunks;
    use crate::core::volume::Volume;

    proptest::proptest! {
        /// The row-wise cell codes equal the per-cell rule at every scale, whether the
        /// scale divides the chunk shape or not, with any part of the chunks held
        /// (whole, by faces or not at all), on u8, u16 and f32 samples; no absent
        /// sample is read.
        #[test]
        fn cell_codes_by_rows_equal_the_cell_rule(
            dims in (2usize..40, 2usize..20, 2usize..12),
            chunk in (1usize..9, 1usize..9, 1usize..9),
            scale in (1u32..5, 1u32..5, 1u32..4),
            seed in 0u64..1_000_000,
            kind in 0u8..3,
        ) {
            let mut rng = crate::core::test_rng::Lcg::new(seed);
            let mut rnd = move || rng.unit();
            let n = dims.0 * dims.1 * dims.2;
            let data = match kind {
                0 => VoxelData::U8((0..n).map(|_| (rnd() * 255.0) as u8).collect()),
                1 => VoxelData::U16((0..n).map(|_| (rnd() * 60000.0) as u16).collect()),
                _ => VoxelData::F32((0..n).map(|_| rnd() * 1000.0 - 3.0).collect()),
            };
            let codec = match kind {
                2 => Codec { offset: -3.0, scale: 1000.0 / 65535.0 },
                _ => Codec { offset: 0.0, scale: 1.0 },
            };
            let v = Volume::new([dims.0, dims.1, dims.2], [1.0; 3], data).unwrap();
            let src = VolumeChunks::new(&v, [chunk.0, chunk.1, chunk.2], "rows");
            let res = held_at_random(&src, &mut rnd);
            let ix = &res.index;
            let s = [scale.0, scale.1, scale.2];
            let level: [u32; 3] =
                std::array::from_fn(|a| ((ix.dims[a] - 1) as u32).div_ceil(s[a]));
            let lo: [u32; 3] = std::array::from_fn(|a| (rnd() * level[a] as f32) as u32 % level[a]);
            let hi: [u32; 3] = std::array::from_fn(|a| {
                lo[a] + 1 + (rnd() * (level[a] - lo[a]) as f32) as u32 % (level[a] - lo[a])
            });
            let region = CellBox::new(lo, hi);
            let got = res.cell_codes(codec, s, &region, false);
            let su = s.map(|v| v as usize);
            let mut at = 0;
            for k in lo[2]..hi[2] {
                for j in lo[1]..hi[1] {
                    for i in lo[0]..hi[0] {
                        let want = res.cell_rule(codec, su, [i, j, k].map(|v| v as usize));
                        proptest::prop_assert_eq!(got[at], want, "cell {} {} {}", i, j, k);
                        at += 1;
                    }
                }
            }
            proptest::prop_assert_eq!(res.misses(), 0, "a sample of an absent chunk was read");
        }
    }
}
