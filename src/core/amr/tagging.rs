//! Bit-packed tags of one region at one pyramid level, one z-layer at a time: what
//! [`super::TagGrid`] is built from.
//!
//! Stored levels test their `[min, max]` entries. Levels that are not stored (the finest
//! ones) are read from the samples; every sample is first mapped to its label
//! ([`Relevance::sample_labels`]), and a cell is irrelevant iff all samples of its window
//! carry one label other than [`SAMPLE_RELEVANT`] — equality compares on 16-bit lanes,
//! with no per-cell range lookup. The window test is separable: labels are merged along
//! z, then y, then x with [`merge`] (equal labels stay, different ones become the
//! marker), each pass a loop over a row that the compiler vectorises. A float sample,
//! whose codes are a range (the floor and ceiling of its position on the code scale,
//! [`Codec::position`]), is labelled as a window of those two codes. A chunk-backed
//! volume's finest level takes the same paths over sample rows copied out of its held
//! chunks, and the cells of its incomplete chunks get their chunk's fill
//! ([`Resident::cells_row`], [`Resident::incomplete_runs`]); its coarser levels, whose
//! cells may span incomplete chunks, take the `[min, max]` path ([`Pyramid::cells`]).
//!
//! At the finest level, colormaps with few runs of irrelevant codes (a threshold, a
//! band: [`SampleRule`]) skip the labels: each sample gives one bit per run (outside
//! it or not), and the window ORs are shifts and ORs of whole words. That drops the
//! table lookup per sample, which was most of the tagging time. A float sample's codes
//! lie inside a run iff its position does. (Float data took the `[min, max]` path
//! before, its colormap changes 4–9× those of u8 data.) On dense data the bit path reads
//! its samples a slab at a time in address order instead ([`SlabTags`]). Rows of one
//! word, most regions on sparse data, skip the loops over words: a u8 or u16 sample row
//! of one run is one word of compares and mask moves, and its cell rows, and
//! [`Layers::reduce`] and [`Layers::extract`], are a few word operations a row (loop and
//! slice overhead had been most of vessels' tagging, ~300 instructions a sample row).

use super::slabs::SlabTags;
use crate::core::brick::CellBox;
use crate::core::pyramid::{Codec, Pyramid};
use crate::core::relevance::{Relevance, SAMPLE_RELEVANT};
use crate::core::resident::Resident;
use crate::core::volume::{Volume, VoxelData, VoxelType};

/// Words of a bit-packed row of `n` cells.
#[inline]
pub fn words(n: usize) -> usize {
    n.div_ceil(64)
}

/// Packs 0/1 bytes into words, bit `i % 64` of word `i / 64` (the tail bits stay 0).
#[inline]
pub fn pack(bits: &[u8], out: &mut [u64]) {
    for (w, chunk) in out.iter_mut().zip(bits.chunks(64)) {
        let mut word = 0u64;
        let mut eights = chunk.chunks_exact(8);
        for (b, c) in eights.by_ref().enumerate() {
            // Eight 0/1 bytes to eight bits in one multiply: byte `i` lands on bit
            // 56 + i, and no two partial products meet.
            let x = u64::from_le_bytes(c.try_into().unwrap());
            word |= (x.wrapping_mul(0x0102_0408_1020_4080) >> 56) << (8 * b);
        }
        let done = chunk.len() / 8 * 8;
        for (b, &x) in eights.remainder().iter().enumerate() {
            word |= (x as u64) << (done + b);
        }
        *w = word;
    }
}

/// The label of a window from two of its parts: equal labels stay, different ones (or
/// the marker) make the marker, which then never goes away.
#[inline]
fn merge(a: u16, b: u16) -> u16 {
    if a == b { a } else { SAMPLE_RELEVANT }
}

/// `acc[i] = merge(acc[i], other[i])`.
#[inline]
fn merge_into(acc: &mut [u16], other: &[u16]) {
    for (a, &b) in acc.iter_mut().zip(other) {
        *a = merge(*a, b);
    }
}

/// Runs of irrelevant codes up to which [`SampleRule`] takes the bit path.
pub const MAX_GAPS: usize = 4;

/// How the cells of levels read from integer samples are tested, built once per
/// colormap.
///
/// A cell is irrelevant iff its window's `[min, max]` lies inside one run of
/// irrelevant codes ([`Relevance::gaps`]): iff, for some run, no sample of its window
/// lies outside the run. With few runs (a colormap that shows the values above or below
/// a threshold has one, a band two) that is one bit per sample and run, ORed over the
/// window along z, y and x 64 cells a word, and ANDed over the runs ([`Tagger`]'s bit
/// path). Other colormaps take the labels ([`Relevance::sample_labels`]).
pub struct SampleRule {
    pub labels: Option<Vec<u16>>,
    /// The runs of irrelevant codes, when at most [`MAX_GAPS`].
    pub gaps: Option<Vec<[u16; 2]>>,
}

impl SampleRule {
    pub fn new(relevance: &Relevance) -> Self {
        SampleRule {
            labels: relevance.sample_labels(),
            gaps: relevance.gaps(MAX_GAPS),
        }
    }
}

/// Tags of `region` at level `l`, layer by layer.
pub struct Tagger<'a> {
    pyramid: &'a Pyramid,
    volume: &'a Volume,
    relevance: &'a Relevance,
    labels: Option<&'a [u16]>,
    gaps: Option<&'a [[u16; 2]]>,
    /// The finest level's tags by slabs, when the bit path computes them that way.
    slabs: Option<&'a SlabTags<'a>>,
    l: usize,
    region: CellBox,
    /// Labelled sample layers (z, labels of the region's sample rectangle) still needed.
    cache: Vec<(usize, Vec<u16>)>,
    /// Layer buffers no longer needed, for reuse.
    spare: Vec<Vec<u16>>,
    /// The sample rectangle's labels merged over the layers of a window (z).
    across_z: Vec<u16>,
    /// One row of those merged over the rows of a window (y).
    across_y: Vec<u16>,
    bytes: Vec<u8>,
    /// Outside-the-gap bits of the sample layers still needed (z, rows of the sample
    /// rectangle), for the bit path, and buffers of those left behind.
    bit_cache: Vec<(usize, Vec<u64>)>,
    bit_spare: Vec<Vec<u64>>,
    /// The bits of two sample layers ORed (along z), for the bit path.
    across_bits: Vec<u64>,
    /// The held chunks of a chunk-backed volume, whose finest level's sample rows are
    /// copied into `row` ([`Resident::cells_row`]) before the bit or label path reads
    /// them.
    resident: Option<&'a Resident>,
    row: VoxelData,
}

impl<'a> Tagger<'a> {
    /// A tagger of `region` (level coordinates) at level `l`, testing samples by `rule`
    /// (integer data only).
    pub fn new(
        pyramid: &'a Pyramid,
        volume: &'a Volume,
        relevance: &'a Relevance,
        rule: &'a SampleRule,
        slabs: Option<&'a SlabTags<'a>>,
        l: usize,
        region: CellBox,
    ) -> Self {
        // Slabs read the samples in address order: not those of a chunk-backed volume.
        let resident = volume.resident();
        Tagger {
            pyramid,
            volume,
            relevance,
            labels: rule.labels.as_deref(),
            gaps: rule.gaps.as_deref(),
            slabs: slabs.filter(|_| resident.is_none()),
            l,
            region,
            cache: Vec::new(),
            spare: Vec::new(),
            across_z: Vec::new(),
            across_y: Vec::new(),
            bytes: Vec::new(),
            bit_cache: Vec::new(),
            bit_spare: Vec::new(),
            across_bits: Vec::new(),
            resident,
            row: match volume.voxel_type() {
                VoxelType::U8 => VoxelData::U8(Vec::new()),
                VoxelType::U16 => VoxelData::U16(Vec::new()),
                VoxelType::F32 => VoxelData::F32(Vec::new()),
            },
        }
    }

    /// Writes the tags of layer `k` (level coordinates) into `out`: `sy` rows of
    /// [`words`]`(sx)` words each, x fastest.
    pub fn layer(&mut self, k: u32, out: &mut [u64]) {
        let r = self.region;
        let [sx, sy, _] = r.size().map(|n| n as usize);
        let wx = words(sx);
        let level = &self.pyramid.levels[self.l];
        self.bytes.resize(sx, 0);
        if level.is_stored() {
            let ahead = k + 1 < r.hi[2];
            let layer = level.dims[0] as usize * level.dims[1] as usize;
            for jj in 0..sy {
                let start = level.index(r.lo[0], r.lo[1] + jj as u32, k);
                // The rows of a layer are a level's row apart and the layers far more:
                // the next layer's row is asked for now (its loads were the stored
                // levels' tagging's main stall).
                if ahead {
                    prefetch_slice(&level.minmax, start + layer, sx);
                }
                for (t, &m) in self.bytes.iter_mut().zip(&level.minmax[start..start + sx]) {
                    *t = self.relevance.test(m) as u8;
                }
                pack(&self.bytes, &mut out[jj * wx..(jj + 1) * wx]);
            }
            return;
        }
        if let Some(gaps) = self.gaps.filter(|_| level.scale == [1; 3]) {
            if let Some(slabs) = self.slabs {
                return slabs.layer(&r, k, out);
            }
            return self.bit_layer(gaps, k, out);
        }
        // A chunk-backed volume's coarser cells may span incomplete chunks: the range
        // path's rule ([`Resident::cell_codes`]).
        let direct = self.resident.is_none() || level.scale == [1; 3];
        let Some(labels) = self.labels.filter(|_| direct) else {
            let b = CellBox::new([r.lo[0], r.lo[1], k], [r.hi[0], r.hi[1], k + 1]);
            let cells = self.pyramid.cells(self.volume, self.l, &b);
            for jj in 0..sy {
                for (t, &m) in self.bytes.iter_mut().zip(&cells[jj * sx..(jj + 1) * sx]) {
                    *t = self.relevance.test(m) as u8;
                }
                pack(&self.bytes, &mut out[jj * wx..(jj + 1) * wx]);
            }
            return;
        };
        let s = level.scale.map(|v| v as usize);
        let dims = self.volume.dims();
        let [[x0, x1], [y0, y1], _] = sample_rect(&r, level.scale, dims);
        let (width, height) = (x1 - x0 + 1, y1 - y0 + 1);
        let z0 = k as usize * s[2];
        let z1 = ((k as usize + 1) * s[2]).min(dims[2] - 1);
        // Label the sample layers of this window (the first is usually the previous
        // window's last); buffers of layers left behind are reused.
        keep_layers(&mut self.cache, &mut self.spare, z0..=z1);
        for z in z0..=z1 {
            if self.cache.iter().any(|(c, _)| *c == z) {
                continue;
            }
            let mut lab = self.spare.pop().unwrap_or_default();
            lab.resize(width * height, 0);
            let plane = dims[0] * dims[1];
            let ahead = z + 1 < dims[2] && z < r.hi[2] as usize * s[2];
            for (yy, row) in lab.chunks_mut(width).enumerate() {
                let at = [x0, x1, y0 + yy, z];
                let (data, start) = sample_row(self.volume, &r, at, &mut self.row);
                // The rows of a small region are short and a plane apart, which the
                // hardware prefetchers miss: ask for the next layer's row now.
                if ahead && self.resident.is_none() {
                    prefetch(data, start + plane, width);
                }
                label_row(data, self.pyramid.codec, labels, start, row);
            }
            self.cache.push((z, lab));
        }
        // Merge along z: one label per sample column of the window.
        let mut layers = self.cache.iter().map(|(_, l)| l);
        let first = layers.next().expect("a window has at least one layer");
        self.across_z.clear();
        self.across_z.extend_from_slice(first);
        for lab in layers {
            merge_into(&mut self.across_z, lab);
        }
        self.across_y.resize(width, 0);
        for jj in 0..sy {
            // Merge along y: the rows of this cell row's windows.
            let j = r.lo[1] as usize + jj;
            let (ya, yb) = (j * s[1] - y0, ((j + 1) * s[1]).min(dims[1] - 1) - y0);
            let row = |y: usize| &self.across_z[y * width..(y + 1) * width];
            self.across_y.copy_from_slice(row(ya));
            for y in ya + 1..=yb {
                merge_into(&mut self.across_y, row(y));
            }
            // Merge along x: a cell is tagged iff its window's label is the marker.
            let m = &self.across_y;
            if s[0] == 1 {
                for (t, w) in self.bytes.iter_mut().zip(m.windows(2)) {
                    *t = (merge(w[0], w[1]) == SAMPLE_RELEVANT) as u8;
                }
            } else {
                for (ii, t) in self.bytes.iter_mut().enumerate() {
                    let a = ii * s[0];
                    let b = ((ii + 1) * s[0]).min(width - 1);
                    let label = m[a + 1..=b].iter().fold(m[a], |acc, &x| merge(acc, x));
                    *t = (label == SAMPLE_RELEVANT) as u8;
                }
            }
            if let Some(res) = self.resident {
                // Finest cells of incomplete chunks: their chunk's fill.
                let (x, jk) = ([r.lo[0] as usize, r.hi[0] as usize], [j, k as usize]);
                res.incomplete_runs(self.pyramid.codec, x, jk, |a, b, codes| {
                    let tag = self.relevance.test(codes) as u8;
                    self.bytes[a - x[0]..b - x[0]].fill(tag);
                });
            }
            pack(&self.bytes, &mut out[jj * wx..(jj + 1) * wx]);
        }
    }
}

/// Samples `x0 ..= x1` of row (y, z) that the finest cells of `region` read, as the
/// samples and the index of the first: the volume's own, or a chunk-backed volume's
/// copied into `buffer` ([`Resident::cells_row`]).
fn sample_row<'v>(
    volume: &'v Volume,
    region: &CellBox,
    [x0, x1, y, z]: [usize; 4],
    buffer: &'v mut VoxelData,
) -> (&'v VoxelData, usize) {
    let Some(res) = volume.resident() else {
        return (volume.data(), volume.index(x0, y, z));
    };
    // The cells whose windows read sample s along an axis: s - 1 and s, in the region.
    let cells = |a: usize, s: usize| {
        s.saturating_sub(1).max(region.lo[a] as usize)..(s + 1).min(region.hi[a] as usize)
    };
    res.cells_row([x0, x1], [y, z], cells(1, y), cells(2, z), buffer);
    (buffer, 0)
}

/// The samples that the windows of `region`'s cells at a level of `scale` span, per
/// axis, closed (a window spans scale + 1 samples, clamped at the volume's last sample).
fn sample_rect(region: &CellBox, scale: [u32; 3], dims: [usize; 3]) -> [[usize; 2]; 3] {
    [0, 1, 2].map(|a| {
        let s = scale[a] as usize;
        [
            region.lo[a] as usize * s,
            (region.hi[a] as usize * s).min(dims[a] - 1),
        ]
    })
}

impl Tagger<'_> {
    /// [`Tagger::layer`] at the finest level for a colormap with few runs of irrelevant
    /// codes, `gaps`: bit `x` of a sample row's plane `g` is set when sample x lies
    /// outside run `g`, and cell (i, j, k) is tagged iff in every plane a bit of samples
    /// i, i + 1 in rows j, j + 1 of layers k, k + 1 is.
    fn bit_layer(&mut self, gaps: &[[u16; 2]], k: u32, out: &mut [u64]) {
        let r = self.region;
        let [sx, sy, _] = r.size().map(|n| n as usize);
        let dims = self.volume.dims();
        let [[x0, x1], [y0, y1], _] = sample_rect(&r, [1; 3], dims);
        let (width, height) = (x1 - x0 + 1, y1 - y0 + 1);
        let (ws, wx) = (words(width), words(sx));
        let (z0, z1) = (k as usize, (k as usize + 1).min(dims[2] - 1));
        // Rows of words: plane g of sample row yy is row yy · planes + g.
        let planes = gaps.len();
        // Sample layers: the first is usually the previous cell layer's last.
        keep_layers(&mut self.bit_cache, &mut self.bit_spare, z0..=z1);
        self.bytes.resize(width.max(sx), 0);
        let plane = dims[0] * dims[1];
        for z in z0..=z1 {
            if self.bit_cache.iter().any(|(c, _)| *c == z) {
                continue;
            }
            let mut bits = self.bit_spare.pop().unwrap_or_default();
            bits.resize(ws * height * planes, 0);
            let bytes = &mut self.bytes[..width];
            let ahead = z + 1 < dims[2] && z < r.hi[2] as usize;
            if self.resident.is_none() {
                let data = self.volume.data();
                let start = self.volume.index(x0, y0, z);
                // The rows are a row of samples apart: the type is matched once.
                let rows = Rows {
                    start,
                    stride: dims[0],
                    count: height,
                };
                // Rows a plane apart escape the hardware prefetchers (as for labels):
                // the next layer's rows are asked for now, a layer's work ahead.
                if ahead {
                    prefetch_rows(data, rows, plane, width);
                }
                outside_rows(data, self.pyramid.codec, rows, gaps, bytes, &mut bits);
            } else {
                for (yy, rows) in bits.chunks_mut(ws * planes.max(1)).enumerate() {
                    let at = [x0, x1, y0 + yy, z];
                    let (data, start) = sample_row(self.volume, &r, at, &mut self.row);
                    for (row, &gap) in rows.chunks_mut(ws).zip(gaps) {
                        outside_bits(data, self.pyramid.codec, start, gap, bytes, row);
                    }
                }
            }
            self.bit_cache.push((z, bits));
        }
        // Along z (the two sample layers ORed once), then y, then x: ORs of whole
        // words.
        let at = |z: usize| {
            self.bit_cache
                .iter()
                .position(|(c, _)| *c == z)
                .expect("cached")
        };
        let (a, b) = (at(z0), at(z1));
        let (a, b) = (&self.bit_cache[a].1, &self.bit_cache[b].1);
        let across = &mut self.across_bits;
        across.clear();
        across.extend(a.iter().zip(b).map(|(x, y)| x | y));
        if planes == 1 && ws == 1 && self.resident.is_none() {
            // One run, rows of one word (vessels' and neurons' regions): the loop below
            // without its slices and inner loops.
            let keep = low_bits(sx);
            for (jj, o) in out[..sy].iter_mut().enumerate() {
                let v = across[jj] | across[(jj + 1).min(height - 1)];
                *o = (v | v >> 1) & keep;
            }
            return;
        }
        for jj in 0..sy {
            let (ya, yb) = (jj, (jj + 1).min(height - 1));
            let row = &mut out[jj * wx..(jj + 1) * wx];
            if planes == 0 {
                row.fill(!0);
            }
            for g in 0..planes {
                let ra = &across[(ya * planes + g) * ws..][..ws];
                let rb = &across[(yb * planes + g) * ws..][..ws];
                for (w, o) in row.iter_mut().enumerate() {
                    let v = ra[w] | rb[w];
                    let next = if w + 1 < ws { ra[w + 1] | rb[w + 1] } else { 0 };
                    // Sample i or i + 1: the word ORed with itself shifted down one bit.
                    let t = v | v >> 1 | next << 63;
                    *o = if g == 0 { t } else { *o & t };
                }
            }
            if !sx.is_multiple_of(64) {
                row[wx - 1] &= (1u64 << (sx % 64)) - 1;
            }
            if let Some(res) = self.resident {
                // Finest cells of incomplete chunks: their chunk's fill.
                let (x, jk) = ([r.lo[0] as usize, r.hi[0] as usize], [y0 + jj, k as usize]);
                res.incomplete_runs(self.pyramid.codec, x, jk, |a, b, codes| {
                    set_bits(row, a - x[0], b - x[0], self.relevance.test(codes));
                });
            }
        }
    }
}

/// Sets bits `a .. b` of `words` to `on`, a word's part at a time.
fn set_bits(words: &mut [u64], a: usize, b: usize, on: bool) {
    let mut i = a;
    while i < b {
        let (w, o) = (i / 64, i % 64);
        let n = (64 - o).min(b - i);
        let m = (!0u64 >> (64 - n)) << o;
        if on {
            words[w] |= m;
        } else {
            words[w] &= !m;
        }
        i += n;
    }
}

/// Keeps the cached sample layers `(z, buffer)` in `zs`; the others' buffers go to
/// `spare` for reuse.
fn keep_layers<T>(
    cache: &mut Vec<(usize, Vec<T>)>,
    spare: &mut Vec<Vec<T>>,
    zs: std::ops::RangeInclusive<usize>,
) {
    let mut i = 0;
    while i < cache.len() {
        if zs.contains(&cache[i].0) {
            i += 1;
        } else {
            spare.push(cache.swap_remove(i).1);
        }
    }
}

/// Sample rows `start + i · stride` for `i < count`.
#[derive(Clone, Copy)]
struct Rows {
    start: usize,
    stride: usize,
    count: usize,
}

/// [`outside_bits`] for each of `rows` (of `bytes.len()` samples) and each of `gaps`:
/// plane `g` of row `i` is `bits[(i · planes + g) · ws ..][.. ws]`, `ws` the words of a
/// row. The sample type is matched once for all rows; on u8 samples with several gaps
/// each 16-sample load is compared with every gap ([`outside_bits_u8_gaps`]).
#[inline]
fn outside_rows(
    data: &VoxelData,
    codec: Codec,
    rows: Rows,
    gaps: &[[u16; 2]],
    bytes: &mut [u8],
    bits: &mut [u64],
) {
    let (n, planes) = (bytes.len(), gaps.len());
    let ws = words(n);
    // Calls `f(first sample, words)` per row and gap.
    #[inline(always)]
    fn each(
        rows: Rows,
        gaps: &[[u16; 2]],
        ws: usize,
        bits: &mut [u64],
        mut f: impl FnMut(usize, [u16; 2], &mut [u64]),
    ) {
        for i in 0..rows.count {
            let start = rows.start + i * rows.stride;
            for (g, &gap) in gaps.iter().enumerate() {
                let at = (i * gaps.len() + g) * ws;
                f(start, gap, &mut bits[at..at + ws]);
            }
        }
    }
    #[cfg(target_arch = "x86_64")]
    match data {
        VoxelData::U8(d) if planes > 1 && gaps.iter().all(|g| g[0] <= 255) => {
            for i in 0..rows.count {
                let out = &mut bits[i * planes * ws..(i + 1) * planes * ws];
                outside_bits_u8_gaps(d, rows.start + i * rows.stride, n, gaps, out);
            }
            return;
        }
        // One run, rows of one word (most regions of sparse data): a word per row.
        VoxelData::U8(d) if planes == 1 && ws == 1 && gaps[0][0] <= 255 => {
            let gap = GapU8::new(gaps[0]);
            return outside_word_rows(rows, n, bits, |at| gap.inside16(d, at));
        }
        VoxelData::U16(d) if planes == 1 && ws == 1 => {
            let gap = GapU16::new(gaps[0]);
            return outside_word_rows(rows, n, bits, |at| gap.inside16(d, at));
        }
        VoxelData::U8(d) if gaps.iter().all(|g| g[0] <= 255) => {
            return each(rows, gaps, ws, bits, |start, gap, out| {
                outside_bits_u8(d, start, n, gap, out)
            });
        }
        VoxelData::U16(d) => {
            return each(rows, gaps, ws, bits, |start, gap, out| {
                outside_bits_u16(d, start, n, gap, out)
            });
        }
        VoxelData::F32(d) => {
            return each(rows, gaps, ws, bits, |start, gap, out| {
                outside_bits_f32(d, codec, start, n, gap, out)
            });
        }
        _ => {}
    }
    each(rows, gaps, ws, bits, |start, gap, out| {
        outside_bits(data, codec, start, gap, bytes, out)
    });
}

/// Bit `x` of `out` set when sample `start + x` lies outside `gap`, for the samples of
/// `bytes.len()` (a scratch row of that length); the bits past them are cleared. A
/// float sample's codes are those `codec` gives it in the pyramid ([`outside_row`]).
#[inline]
pub(super) fn outside_bits(
    data: &VoxelData,
    codec: Codec,
    start: usize,
    gap: [u16; 2],
    bytes: &mut [u8],
    out: &mut [u64],
) {
    #[cfg(target_arch = "x86_64")]
    match data {
        VoxelData::U8(d) if gap[0] <= 255 => {
            return outside_bits_u8(d, start, bytes.len(), gap, out);
        }
        VoxelData::U16(d) => return outside_bits_u16(d, start, bytes.len(), gap, out),
        VoxelData::F32(d) => return outside_bits_f32(d, codec, start, bytes.len(), gap, out),
        _ => {}
    }
    outside_row(data, codec, start, gap, bytes);
    out.fill(0);
    pack(bytes, out);
}

/// Writes `out` from `inside16(i)`, the inside-the-gap bits of samples `i .. i + 16` (`i`
/// a multiple of 16 below `n`): a bit is set where its sample lies outside, and bits
/// past `n` are cleared. What the mask-move paths below share.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn outside_words(n: usize, out: &mut [u64], inside16: impl Fn(usize) -> u64) {
    for (w, o) in out.iter_mut().enumerate() {
        let mut word = 0u64;
        for q in 0..4 {
            let i = 64 * w + 16 * q;
            if i >= n {
                break;
            }
            word |= (!inside16(i) & 0xffff) << (16 * q);
        }
        let valid = n.saturating_sub(64 * w).min(64);
        *o = if valid == 64 {
            word
        } else {
            word & ((1u64 << valid) - 1)
        };
    }
}

/// `N` samples of `d` from `at` (zeros past its end): what a vector load past the
/// samples' end reads instead.
#[cfg(target_arch = "x86_64")]
#[inline]
fn tail<T: Copy + Default, const N: usize>(d: &[T], at: usize) -> [T; N] {
    let mut v = [T::default(); N];
    let rest = d.get(at..).unwrap_or_default();
    let n = rest.len().min(N);
    v[..n].copy_from_slice(&rest[..n]);
    v
}

/// [`outside_bits`] for u8 samples, 16 compares and a mask move at a time (SSE2 is part
/// of the x86-64 baseline): no byte row and no scalar tail, which on short rows (vessels'
/// average 15 samples) cost as much as the compares.
#[cfg(target_arch = "x86_64")]
#[inline]
fn outside_bits_u8(d: &[u8], start: usize, n: usize, gap: [u16; 2], out: &mut [u64]) {
    let gap = GapU8::new(gap);
    outside_words(n, out, |i| gap.inside16(d, start + i));
}

/// One run of irrelevant u8 codes as SSE2 vectors: what the u8 mask-move paths compare
/// 16 samples with.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct GapU8 {
    lo: std::arch::x86_64::__m128i,
    span: std::arch::x86_64::__m128i,
}

#[cfg(target_arch = "x86_64")]
impl GapU8 {
    #[inline(always)]
    fn new([lo, hi]: [u16; 2]) -> Self {
        use std::arch::x86_64::*;
        let span = (hi.min(255) - lo) as u8;
        // SAFETY: SSE2 is in the x86-64 baseline.
        unsafe {
            GapU8 {
                lo: _mm_set1_epi8(lo as u8 as i8),
                span: _mm_set1_epi8(span as i8),
            }
        }
    }

    /// Bit `b` set when sample `at + b` (`b < 16`) lies inside the run.
    #[inline(always)]
    fn inside16(self, d: &[u8], at: usize) -> u64 {
        self.inside(load16_u8(d, at))
    }

    /// Bit `b` set when lane `b` of `v` lies inside the run.
    #[inline(always)]
    fn inside(self, v: std::arch::x86_64::__m128i) -> u64 {
        use std::arch::x86_64::*;
        // SAFETY: SSE2 is in the x86-64 baseline.
        unsafe {
            // Inside the gap: x - lo <= span (unsigned) iff min(x - lo, span) == x - lo.
            let x = _mm_sub_epi8(v, self.lo);
            _mm_movemask_epi8(_mm_cmpeq_epi8(_mm_min_epu8(x, self.span), x)) as u16 as u64
        }
    }
}

/// Samples `at .. at + 16` of `d` (zeros past its end).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn load16_u8(d: &[u8], at: usize) -> std::arch::x86_64::__m128i {
    use std::arch::x86_64::*;
    // SAFETY: SSE2 is in the x86-64 baseline; the load reads 16 bytes inside `d`
    // (`at + 16 <= d.len()`) or a local copy.
    unsafe {
        if at + 16 <= d.len() {
            _mm_loadu_si128(d.as_ptr().add(at) as *const __m128i)
        } else {
            _mm_loadu_si128(tail::<u8, 16>(d, at).as_ptr() as *const __m128i)
        }
    }
}

/// The outside-the-run word of each of `rows`, of `n ≤ 64` samples, from
/// `inside16(at)`, the inside bits of samples `at .. at + 16`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn outside_word_rows(rows: Rows, n: usize, bits: &mut [u64], inside16: impl Fn(usize) -> u64) {
    debug_assert!(n <= 64);
    for (r, o) in bits[..rows.count].iter_mut().enumerate() {
        let start = rows.start + r * rows.stride;
        let mut word = 0u64;
        let mut i = 0;
        while i < n {
            word |= (!inside16(start + i) & 0xffff) << i;
            i += 16;
        }
        *o = word & low_bits(n);
    }
}

/// The low `n ≤ 64` bits set.
#[inline]
fn low_bits(n: usize) -> u64 {
    if n >= 64 { !0 } else { (1u64 << n) - 1 }
}

/// [`outside_bits_u8`] for several gaps (at most [`MAX_GAPS`], each starting at a
/// code ≤ 255) at once: each 16-sample load is compared with every gap. `out` holds the
/// planes one after the other, [`words`]`(n)` words each.
#[cfg(target_arch = "x86_64")]
#[inline]
fn outside_bits_u8_gaps(d: &[u8], start: usize, n: usize, gaps: &[[u16; 2]], out: &mut [u64]) {
    let ws = words(n);
    let planes = gaps.len().min(MAX_GAPS);
    let mut vgaps = [GapU8::new([0, 0]); MAX_GAPS];
    for (v, &gap) in vgaps.iter_mut().zip(gaps) {
        *v = GapU8::new(gap);
    }
    for w in 0..ws {
        let mut word = [0u64; MAX_GAPS];
        for q in 0..4 {
            let i = 64 * w + 16 * q;
            if i >= n {
                break;
            }
            let v = load16_u8(d, start + i);
            for g in 0..planes {
                word[g] |= (!vgaps[g].inside(v) & 0xffff) << (16 * q);
            }
        }
        let keep = low_bits(n.saturating_sub(64 * w));
        for g in 0..planes {
            out[g * ws + w] = word[g] & keep;
        }
    }
}

/// [`outside_bits`] for u16 samples, as [`outside_bits_u8`] does for u8: 16 samples
/// make 16 bits through two compares, a pack and a mask move.
#[cfg(target_arch = "x86_64")]
#[inline]
fn outside_bits_u16(d: &[u16], start: usize, n: usize, gap: [u16; 2], out: &mut [u64]) {
    let gap = GapU16::new(gap);
    outside_words(n, out, |i| gap.inside16(d, start + i));
}

/// One run of irrelevant u16 codes as SSE2 vectors ([`GapU8`] for u16 samples).
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct GapU16 {
    lo: std::arch::x86_64::__m128i,
    span: std::arch::x86_64::__m128i,
}

#[cfg(target_arch = "x86_64")]
impl GapU16 {
    #[inline(always)]
    fn new([lo, hi]: [u16; 2]) -> Self {
        use std::arch::x86_64::*;
        // SAFETY: SSE2 is in the x86-64 baseline.
        unsafe {
            GapU16 {
                lo: _mm_set1_epi16(lo as i16),
                span: _mm_set1_epi16((hi - lo) as i16),
            }
        }
    }

    /// Bit `b` set when sample `at + b` (`b < 16`) lies inside the run: two compares
    /// of eight, a pack and a mask move.
    #[inline(always)]
    fn inside16(self, d: &[u16], at: usize) -> u64 {
        use std::arch::x86_64::*;
        // SAFETY: SSE2 is in the x86-64 baseline; every load reads 8 samples inside `d`
        // (`at + 8 <= d.len()`) or a local copy.
        unsafe {
            // Lanes inside the gap: x - lo <= span (unsigned) iff x - lo - span
            // saturates to 0.
            let inside = |at: usize| {
                let v = if at + 8 <= d.len() {
                    _mm_loadu_si128(d.as_ptr().add(at) as *const __m128i)
                } else {
                    _mm_loadu_si128(tail::<u16, 8>(d, at).as_ptr() as *const __m128i)
                };
                let x = _mm_subs_epu16(_mm_sub_epi16(v, self.lo), self.span);
                _mm_cmpeq_epi16(x, _mm_setzero_si128())
            };
            let both = _mm_packs_epi16(inside(at), inside(at + 8));
            _mm_movemask_epi8(both) as u16 as u64
        }
    }
}

/// [`outside_bits`] for f32 samples: positions on the code scale as
/// [`Codec::position`] computes them (the same operations, four lanes at once, so the
/// same values), inside the gap iff `lo <= t <= hi`, four bits per mask move.
#[cfg(target_arch = "x86_64")]
#[inline]
fn outside_bits_f32(
    d: &[f32],
    codec: Codec,
    start: usize,
    n: usize,
    [lo, hi]: [u16; 2],
    out: &mut [u64],
) {
    use std::arch::x86_64::*;
    // SAFETY: SSE2 is in the x86-64 baseline; every load reads 4 samples inside `d`
    // (`at + 4 <= d.len()`) or a local copy.
    unsafe {
        let (offset, inv) = (_mm_set1_ps(codec.offset), _mm_set1_ps(1.0 / codec.scale));
        let (top, zero) = (_mm_set1_ps(65535.0), _mm_setzero_ps());
        let (vlo, vhi) = (_mm_set1_ps(lo as f32), _mm_set1_ps(hi as f32));
        let inside = |at: usize| {
            let x = if at + 4 <= d.len() {
                _mm_loadu_ps(d.as_ptr().add(at))
            } else {
                _mm_loadu_ps(tail::<f32, 4>(d, at).as_ptr())
            };
            // No sample is NaN (`Volume` refuses them), so max/min clamp as `clamp`.
            let t = _mm_min_ps(
                _mm_max_ps(_mm_mul_ps(_mm_sub_ps(x, offset), inv), zero),
                top,
            );
            _mm_movemask_ps(_mm_and_ps(_mm_cmple_ps(vlo, t), _mm_cmple_ps(t, vhi))) as u64
        };
        outside_words(n, out, |i| {
            (0..4).fold(0, |m, q| m | inside(start + i + 4 * q) << (4 * q))
        });
    }
}

/// `out[x] = 1` when sample `start + x` lies outside `[lo, hi]`: a wrapping difference
/// compared once, so that the loop vectorises. A float sample stands for the codes
/// `floor(t) ..= ceil(t)` of its position `t` on `codec`'s scale (as the pyramid folds
/// it), which lie inside the run iff `lo <= t <= hi`: `t` is computed as the pyramid
/// computes it, so both agree on every sample.
#[inline]
fn outside_row(data: &VoxelData, codec: Codec, start: usize, [lo, hi]: [u16; 2], out: &mut [u8]) {
    let n = out.len();
    match data {
        // u8 data holds no code above 255: a run up there holds no sample.
        VoxelData::U8(_) if lo > 255 => out.fill(1),
        VoxelData::U8(d) => {
            let (lo, span) = (lo as u8, (hi.min(255) - lo) as u8);
            for (o, &v) in out.iter_mut().zip(&d[start..start + n]) {
                *o = (v.wrapping_sub(lo) > span) as u8;
            }
        }
        VoxelData::U16(d) => {
            for (o, &v) in out.iter_mut().zip(&d[start..start + n]) {
                *o = (v.wrapping_sub(lo) > hi - lo) as u8;
            }
        }
        VoxelData::F32(d) => {
            let (lo, hi) = (lo as f32, hi as f32);
            for (o, &x) in out.iter_mut().zip(&d[start..start + n]) {
                let t = codec.position(x);
                *o = !(lo <= t && t <= hi) as u8;
            }
        }
    }
}

/// Tags of a region at one level, bit-packed along x: [`words`]`(sx)` words per row, rows
/// y fastest, then layers. A virtual level's region is tagged at the next finer level
/// once; its own tags are reduced from those ([`Layers::reduce`]: a cell is tagged iff
/// one of its finer cells is, because its window is the union of theirs and they
/// overlap), and the finer level's regions, which lie inside, are cut out of them
/// ([`Layers::extract`]) instead of reading the samples again.
pub struct Layers {
    pub region: CellBox,
    wx: usize,
    rows: Vec<u64>,
}

impl Layers {
    /// The tags of `region` (level coordinates); each run of consecutive layers
    /// ([`for_layer_runs`]) gets its own `fill = make()`, and `fill(k, words)` writes
    /// layer `k`.
    pub fn new<F: FnMut(u32, &mut [u64])>(region: CellBox, make: impl Fn() -> F + Sync) -> Self {
        let [sx, sy, sz] = region.size().map(|n| n as usize);
        let wx = words(sx);
        let mut rows = vec![0u64; wx * sy * sz];
        for_layer_runs(&mut rows, wx * sy, &mut [], 0, sx * sy, || {
            let mut fill = make();
            move |kk: usize, layer: &mut [u64], _: &mut [u64]| fill(region.lo[2] + kk as u32, layer)
        });
        Layers { region, wx, rows }
    }

    /// Where row (j, k) (level coordinates) starts in `rows`.
    #[inline]
    fn at(&self, j: u32, k: u32) -> usize {
        let sy = (self.region.hi[1] - self.region.lo[1]) as usize;
        ((j - self.region.lo[1]) as usize + sy * (k - self.region.lo[2]) as usize) * self.wx
    }

    /// Row (j, k) in level coordinates.
    #[inline]
    fn row(&self, j: u32, k: u32) -> &[u64] {
        let at = self.at(j, k);
        &self.rows[at..at + self.wx]
    }

    /// Writes layer `k` of `sub` (inside the region) as rows of [`words`]`(sub's sx)`.
    pub fn extract(&self, sub: &CellBox, k: u32, out: &mut [u64]) {
        let n = (sub.hi[0] - sub.lo[0]) as usize;
        let w = words(n);
        let a = (sub.lo[0] - self.region.lo[0]) as usize;
        if self.wx == 1 {
            // Rows of one word (most regions of sparse data): a shift and a mask.
            // The sub-box's rows of layer `k` are consecutive.
            let keep = low_bits(n);
            let (at, rows) = (self.at(sub.lo[1], k), out.len());
            for (o, &row) in out.iter_mut().zip(&self.rows[at..at + rows]) {
                *o = row >> a & keep;
            }
            return;
        }
        for (jj, o) in out.chunks_mut(w).enumerate() {
            bits_at(self.row(sub.lo[1] + jj as u32, k), 0, a, n, o);
        }
    }

    /// Writes layer `k` of `coarse`, a region of the level `f` times coarser per axis
    /// whose cells map onto this region (clamped at its upper end): a coarse cell is
    /// tagged iff one of its cells here is.
    pub fn reduce(&self, coarse: &CellBox, f: [u32; 3], k: u32, out: &mut [u64]) {
        let r = &self.region;
        let n = (coarse.hi[0] - coarse.lo[0]) as usize;
        let w = words(n);
        let (z0, z1) = (k * f[2], ((k + 1) * f[2]).min(r.hi[2]));
        if self.wx == 1 && f[0] == 2 && f[1] == 2 {
            // Rows of one word (most regions of sparse data) and pairs of fine rows: each
            // fine layer's rows ORed pairwise into the coarse rows, then bit pairs merged.
            let sy = (r.hi[1] - r.lo[1]) as usize;
            let first = (2 * coarse.lo[1] - r.lo[1]) as usize;
            out.fill(0);
            for z in z0..z1 {
                let at = (z - r.lo[2]) as usize * sy;
                let layer = &self.rows[at + first.min(sy)..at + sy];
                for (o, pair) in out.iter_mut().zip(layer.chunks(2)) {
                    *o |= pair.iter().fold(0, |a, &b| a | b);
                }
            }
            for o in out.iter_mut() {
                *o = compact_pairs(*o);
            }
            return;
        }
        if self.wx == 1 && f[0] == 2 {
            // Rows of one word, other factors along y: the same row by row.
            for (jj, o) in out.iter_mut().enumerate() {
                let j = coarse.lo[1] + jj as u32;
                let (y0, y1) = (j * f[1], ((j + 1) * f[1]).min(r.hi[1]));
                let mut acc = 0;
                for z in z0..z1 {
                    for y in y0..y1 {
                        acc |= self.rows[self.at(y, z)];
                    }
                }
                *o = compact_pairs(acc);
            }
            return;
        }
        let mut acc = vec![0u64; self.wx];
        for (jj, o) in out.chunks_mut(w).enumerate() {
            let j = coarse.lo[1] + jj as u32;
            let (y0, y1) = (j * f[1], ((j + 1) * f[1]).min(r.hi[1]));
            acc.fill(0);
            for z in z0..z1 {
                for y in y0..y1 {
                    for (a, &b) in acc.iter_mut().zip(self.row(y, z)) {
                        *a |= b;
                    }
                }
            }
            let fine = (r.hi[0] - r.lo[0]) as usize;
            match f[0] {
                1 => o.copy_from_slice(&acc[..w]),
                2 => {
                    for (i, ow) in o.iter_mut().enumerate() {
                        let lo = compact_pairs(acc[2 * i]);
                        let hi = acc.get(2 * i + 1).map_or(0, |&x| compact_pairs(x));
                        *ow = lo | hi << 32;
                    }
                }
                fx => {
                    let fx = fx as usize;
                    o.fill(0);
                    for i in 0..n {
                        if ones(&acc, i * fx, ((i + 1) * fx).min(fine)) > 0 {
                            o[i / 64] |= 1 << (i % 64);
                        }
                    }
                }
            }
        }
    }
}

/// Cells of a run of layers that is worth a task of its own.
const RUN_CELLS: usize = 1 << 21;

/// Calls `fill(kk, a_layer, b_layer)` for every layer `kk` of `a` (`a_len` words a
/// layer) and of `b` (`b_len` words a layer; `b` may be empty), in runs of consecutive
/// layers of at least [`RUN_CELLS`] cells that run in parallel (a large region would
/// otherwise be tagged on one thread). Each run gets its own `fill = make()`: a tagger
/// reuses one layer's labelled samples for the next, so runs are consecutive layers.
pub fn for_layer_runs<F: FnMut(usize, &mut [u64], &mut [u64])>(
    a: &mut [u64],
    a_len: usize,
    b: &mut [u64],
    b_len: usize,
    cells_per_layer: usize,
    make: impl Fn() -> F + Sync,
) {
    layer_runs(RUN_CELLS, a, a_len, b, b_len, cells_per_layer, make)
}

/// [`for_layer_runs`] with runs of at least `run_cells` cells.
fn layer_runs<F: FnMut(usize, &mut [u64], &mut [u64])>(
    run_cells: usize,
    a: &mut [u64],
    a_len: usize,
    b: &mut [u64],
    b_len: usize,
    cells_per_layer: usize,
    make: impl Fn() -> F + Sync,
) {
    use rayon::prelude::*;
    let layers = a.len().checked_div(a_len).unwrap_or(0);
    if layers == 0 {
        return;
    }
    let per = (run_cells / cells_per_layer.max(1)).clamp(1, layers);
    let run = |r: usize, a: &mut [u64], b: &mut [u64]| {
        let mut fill = make();
        let mut bs = b.chunks_mut(b_len.max(1));
        for (i, layer) in a.chunks_mut(a_len).enumerate() {
            fill(r * per + i, layer, bs.next().unwrap_or(&mut []));
        }
    };
    if per >= layers {
        return run(0, a, b);
    }
    if b.is_empty() {
        a.par_chunks_mut(a_len * per)
            .enumerate()
            .for_each(|(r, a)| run(r, a, &mut []));
    } else {
        a.par_chunks_mut(a_len * per)
            .zip(b.par_chunks_mut(b_len * per))
            .enumerate()
            .for_each(|(r, (a, b))| run(r, a, b));
    }
}

/// Bits `a .. a + n` of a row, of which `row` holds the words from word `w0` on, into
/// `out` from bit 0: bits outside `row` read 0, the tail bits are cleared.
#[inline]
pub fn bits_at(row: &[u64], w0: usize, a: usize, n: usize, out: &mut [u64]) {
    let word = |q: usize| {
        q.checked_sub(w0)
            .and_then(|i| row.get(i))
            .copied()
            .unwrap_or(0)
    };
    let (q, s) = (a / 64, a % 64);
    for (i, o) in out.iter_mut().enumerate() {
        let lo = word(q + i);
        *o = if s == 0 {
            lo
        } else {
            lo >> s | word(q + i + 1) << (64 - s)
        };
    }
    if let Some(last) = out.last_mut().filter(|_| !n.is_multiple_of(64)) {
        *last &= (1u64 << (n % 64)) - 1;
    }
}

/// The OR of each bit pair of `x` (bits 2i, 2i + 1), packed into the low 32 bits.
#[inline]
fn compact_pairs(x: u64) -> u64 {
    let mut x = (x | x >> 1) & 0x5555_5555_5555_5555;
    x = (x | x >> 1) & 0x3333_3333_3333_3333;
    x = (x | x >> 2) & 0x0F0F_0F0F_0F0F_0F0F;
    x = (x | x >> 4) & 0x00FF_00FF_00FF_00FF;
    x = (x | x >> 8) & 0x0000_FFFF_0000_FFFF;
    (x | x >> 16) & 0x0000_0000_FFFF_FFFF
}

/// Hints the cache lines of samples `start .. start + n` into the cache (a no-op off
/// x86-64).
#[inline]
pub(super) fn prefetch(data: &VoxelData, start: usize, n: usize) {
    let row = Rows {
        start,
        stride: 0,
        count: 1,
    };
    prefetch_rows(data, row, 0, n);
}

/// [`prefetch`] of samples `0 .. n` of each of `rows`, `offset` samples on: the type
/// matched once for all rows.
#[inline]
fn prefetch_rows(data: &VoxelData, rows: Rows, offset: usize, n: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        let (ptr, len, size) = match data {
            VoxelData::U8(d) => (d.as_ptr() as *const i8, d.len(), 1),
            VoxelData::U16(d) => (d.as_ptr() as *const i8, d.len() * 2, 2),
            VoxelData::F32(d) => (d.as_ptr() as *const i8, d.len() * 4, 4),
        };
        for i in 0..rows.count {
            let a = (rows.start + offset + i * rows.stride) * size;
            prefetch_bytes(ptr, len, a, a + n * size);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (data, rows, offset, n);
}

/// [`prefetch`] of entries `start .. start + n` of `items`.
#[inline]
fn prefetch_slice<T>(items: &[T], start: usize, n: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        let size = std::mem::size_of::<T>();
        let len = std::mem::size_of_val(items);
        let ptr = items.as_ptr() as *const i8;
        prefetch_bytes(ptr, len, start * size, (start + n) * size);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (items, start, n);
}

/// Hints the cache lines of bytes `a .. b` (clamped to `len`) of the allocation at `ptr`.
#[cfg(target_arch = "x86_64")]
#[inline]
fn prefetch_bytes(ptr: *const i8, len: usize, a: usize, b: usize) {
    use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
    let mut at = a;
    while at < b.min(len) {
        // SAFETY: `at` lies inside the allocation of `len` bytes at `ptr`, and a
        // prefetch only hints the cache (SSE is part of the x86-64 baseline).
        unsafe { _mm_prefetch::<_MM_HINT_T0>(ptr.add(at)) };
        at = (at | 63) + 1;
    }
}

/// Labels of `row.len()` samples from `start`. A float sample stands for its codes
/// `floor(t)` and `ceil(t)` ([`Codec::position`]), whose merged label is the one a window
/// holding both would get: the window rule then applies to the codes of all its samples.
#[inline]
fn label_row(data: &VoxelData, codec: Codec, labels: &[u16], start: usize, row: &mut [u16]) {
    let n = row.len();
    match data {
        VoxelData::U8(d) => {
            for (o, &x) in row.iter_mut().zip(&d[start..start + n]) {
                *o = labels[x as usize];
            }
        }
        VoxelData::U16(d) => {
            for (o, &x) in row.iter_mut().zip(&d[start..start + n]) {
                *o = labels[x as usize];
            }
        }
        VoxelData::F32(d) => {
            for (o, &x) in row.iter_mut().zip(&d[start..start + n]) {
                let t = codec.position(x);
                *o = merge(labels[t.floor() as usize], labels[t.ceil() as usize]);
            }
        }
    }
}

/// Set bits among bits `a .. b` of `words`.
#[inline]
pub fn ones(words: &[u64], a: usize, b: usize) -> u32 {
    BitSpan::new(a, b).map_or(0, |s| s.ones(words))
}

/// The bits `a .. b` of a row with its end words' masks made once: the signature scans
/// count the same span of every row of a box.
#[derive(Clone, Copy, Debug)]
pub struct BitSpan {
    wa: usize,
    wb: usize,
    ma: u64,
    mb: u64,
}

impl BitSpan {
    /// The span `a .. b`; `None` when empty.
    #[inline]
    pub fn new(a: usize, b: usize) -> Option<BitSpan> {
        if a >= b {
            return None;
        }
        let (wa, wb) = (a / 64, (b - 1) / 64);
        let (mut ma, mb) = (!0u64 << (a % 64), !0u64 >> (63 - (b - 1) % 64));
        if wa == wb {
            ma &= mb;
        }
        Some(BitSpan { wa, wb, ma, mb })
    }

    /// The span's mask within its one word; only for spans inside word 0.
    #[inline]
    pub fn ones_mask(&self) -> u64 {
        debug_assert!(self.wa == 0 && self.wb == 0);
        self.ma
    }

    /// Set bits of the span in `words`.
    #[inline]
    pub fn ones(&self, words: &[u64]) -> u32 {
        if self.wa == self.wb {
            return (words[self.wa] & self.ma).count_ones();
        }
        let mut n =
            (words[self.wa] & self.ma).count_ones() + (words[self.wb] & self.mb).count_ones();
        for w in &words[self.wa + 1..self.wb] {
            n += w.count_ones();
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::pyramid::PyramidOptions;
    use crate::core::test_rng::Lcg;
    use crate::core::transfer::{Interpolation, TransferFunction};

    /// A cell whose window holds samples of both runs of a band colormap (0 below the
    /// band, 250 above) is relevant although none of its samples is. Put on the last
    /// row (or layer) of a stored cell whose neighbour above is all zeros (so
    /// irrelevant), it needs the sample row the two share: a bit path that left the
    /// rows under irrelevant stored cells unread would still have to read that one.
    #[test]
    fn a_cell_spanning_both_runs_at_a_stored_border_keeps_its_tag() {
        let n = 20;
        let table: Vec<[f32; 4]> = (0..32)
            .map(|i| [1.0, 1.0, 1.0, if (8..=20).contains(&i) { 0.2 } else { 0.0 }])
            .collect();
        // The finest stored level's scale s (the levels follow from the dims alone).
        let zeros = Volume::new([n; 3], [1.0; 3], VoxelData::U8(vec![0; n * n * n])).unwrap();
        let shape = Pyramid::build(&zeros, PyramidOptions::default(), &|_, _| {}).unwrap();
        let stored = shape.levels.iter().rev().find(|l| !l.minmax.is_empty());
        let s = stored.unwrap().scale[1] as usize;
        assert!(
            s > 1 && !shape.finest().is_stored(),
            "virtual finest levels"
        );
        for axis in [1, 2] {
            let mut values = vec![0u8; n * n * n];
            // Samples s - 1 along `axis` (the last of stored cell 0's cells; its window
            // ends at sample s, the first of stored cell 1) are 250.
            for a in 0..n {
                for b in 4..12 {
                    let (y, z) = if axis == 1 { (s - 1, a) } else { (a, s - 1) };
                    values[b + n * (y + n * z)] = 250;
                }
            }
            values[n * n * n - 1] = 250;
            let v = Volume::new([n; 3], [1.0; 3], VoxelData::U8(values)).unwrap();
            let p = Pyramid::build(&v, PyramidOptions::default(), &|_, _| {}).unwrap();
            let tf =
                TransferFunction::from_table((0.0, 250.0), table.clone(), Interpolation::Linear);
            let rel = Relevance::new(&tf, &p, v.spacing(), 0.03);
            let rule = SampleRule::new(&rel);
            assert_eq!(
                rule.gaps.as_ref().map(Vec::len),
                Some(2),
                "a band: two runs"
            );
            let l = p.levels.len() - 1;
            let d = p.levels[l].dims;
            for region in [CellBox::new([0; 3], d), CellBox::new([2, 1, 1], [15, 9, 9])] {
                let mut t = Tagger::new(&p, &v, &rel, &rule, None, l, region);
                let bad = first_mismatch(&mut t, &p, &v, &rel, l, region);
                assert_eq!(bad, None, "axis {axis}, region {region:?}");
            }
        }
    }

    /// The fused u8 path gives the bits of the byte row and pack, for every row length
    /// up to 200, starts that end at the buffer's last sample, and gaps at both ends of
    /// the range.
    #[test]
    fn outside_bits_equal_the_byte_row() {
        let mut rng = Lcg::new(9);
        let samples: Vec<u8> = (0..700).map(|_| (rng.next() >> 56) as u8).collect();
        let unit = Codec {
            offset: 0.0,
            scale: 1.0,
        };
        // u16 and f32 samples spread over many codes; f32 positions land between codes
        // and on them (a scale of 1/4), and are clamped at both ends.
        let cases = [
            (VoxelData::U8(samples.clone()), unit),
            (
                VoxelData::U16(
                    samples
                        .iter()
                        .map(|&v| v as u16 * 251 + v as u16 % 7)
                        .collect(),
                ),
                unit,
            ),
            (
                VoxelData::F32(samples.iter().map(|&v| v as f32 * 0.37 - 20.0).collect()),
                Codec {
                    offset: -3.0,
                    scale: 0.25,
                },
            ),
        ];
        let gaps = [
            [0u16, 0],
            [0, 90],
            [40, 200],
            [255, 255],
            [250, 300],
            [0, 255],
            [300, 40000],
            [0, 65535],
            [65535, 65535],
        ];
        for (data, codec) in &cases {
            for gap in gaps {
                for n in 1..=200usize {
                    for start in [0, 3, 300, samples.len() - n, samples.len() - n - 1] {
                        let mut bytes = vec![0u8; n];
                        let mut want = vec![0u64; words(n)];
                        outside_row(data, *codec, start, gap, &mut bytes);
                        pack(&bytes, &mut want);
                        let mut got = vec![!0u64; words(n)];
                        outside_bits(data, *codec, start, gap, &mut bytes, &mut got);
                        let ty = data.voxel_type();
                        assert_eq!(got, want, "{ty} gap {gap:?} n {n} start {start}");
                    }
                }
            }
        }
    }

    #[test]
    fn pack_equals_bit_by_bit() {
        let mut rng = Lcg::new(5);
        for n in [0usize, 1, 7, 8, 9, 63, 64, 65, 130, 200] {
            let bits: Vec<u8> = (0..n).map(|_| (rng.next() >> 62 & 1) as u8).collect();
            let mut out = vec![!0u64; words(n)];
            pack(&bits, &mut out);
            for i in 0..words(n) * 64 {
                let want = bits.get(i).copied().unwrap_or(0) as u64;
                assert_eq!(out[i / 64] >> (i % 64) & 1, want, "n {n} bit {i}");
            }
        }
    }

    #[test]
    fn set_bits_equals_bit_by_bit() {
        for (a, b) in [
            (0, 0),
            (0, 1),
            (3, 64),
            (63, 65),
            (0, 128),
            (5, 190),
            (64, 129),
        ] {
            for on in [false, true] {
                let mut got = vec![if on { 0 } else { !0u64 }; 3];
                set_bits(&mut got, a, b, on);
                for i in 0..192 {
                    let bit = got[i / 64] >> (i % 64) & 1 == 1;
                    assert_eq!(bit, (a..b).contains(&i) == on, "{a}..{b} {on} bit {i}");
                }
            }
        }
    }

    #[test]
    fn ones_counts_ranges() {
        let w = [0xF0F0_0000_0000_000Fu64, !0, 0b1011];
        let bit = |i: usize| (w[i / 64] >> (i % 64) & 1) as u32;
        for a in 0..192 {
            for b in a..=192 {
                assert_eq!(ones(&w, a, b), (a..b).map(bit).sum::<u32>(), "{a}..{b}");
            }
        }
    }

    /// A random smooth-ish volume (so that uniform windows occur): u8, u16 or f32 for
    /// `kind` 0, 1, 2; its pyramid with `factor`; a random colormap's relevance (a few
    /// ramps and bands when `ramps`, which [`SampleRule`] tests by gaps; else entries
    /// visible at random), and the random stream that made them.
    fn random_case(
        dims: (usize, usize, usize),
        seed: u64,
        kind: u8,
        factor: [u32; 3],
        nearest: bool,
        ramps: bool,
    ) -> (Volume, Pyramid, Relevance, impl FnMut() -> f32) {
        let mut rng = Lcg::new(seed);
        let mut rnd = move || rng.unit();
        let n = dims.0 * dims.1 * dims.2;
        let data = match kind {
            0 => VoxelData::U8(
                (0..n)
                    .map(|i| ((i % 5) as f32 * 60.0 * rnd()) as u8)
                    .collect(),
            ),
            1 => VoxelData::U16(
                (0..n)
                    .map(|i| ((i % 7) as f32 * 300.0 * rnd()) as u16)
                    .collect(),
            ),
            _ => VoxelData::F32((0..n).map(|i| (i % 5) as f32 * 60.0 * rnd()).collect()),
        };
        let v = Volume::new([dims.0, dims.1, dims.2], [1.0; 3], data).unwrap();
        let options = PyramidOptions {
            min_extent: 1,
            factor,
            ..Default::default()
        };
        let p = Pyramid::build(&v, options, &|_, _| {}).unwrap();
        let mut table: Vec<[f32; 4]> = (0..32)
            .map(|_| [1.0, 1.0, 1.0, if rnd() < 0.6 { 0.0 } else { rnd() * 0.3 }])
            .collect();
        if ramps {
            table.iter_mut().for_each(|e| e[3] = 0.0);
            for _ in 0..1 + (rnd() * 3.0) as usize {
                let at = (rnd() * 32.0) as usize;
                for e in &mut table[at..(at + 1 + (rnd() * 8.0) as usize).min(32)] {
                    e[3] = 0.05 + rnd() * 0.3;
                }
            }
        }
        let (lo, hi) = v.range();
        let interp = if nearest {
            Interpolation::Nearest
        } else {
            Interpolation::Linear
        };
        let tf = TransferFunction::from_table((lo, hi.max(lo + 1.0)), table, interp);
        let rel = Relevance::new(&tf, &p, v.spacing(), 0.03);
        (v, p, rel, rnd)
    }

    /// A 32-entry colormap visible above (`shape` 0) or below (1) a random threshold,
    /// in a random band (2), all but a band (3), or everywhere (4): at most two runs of
    /// irrelevant codes.
    fn shaped_table(shape: u8, rnd: &mut impl FnMut() -> f32) -> Vec<[f32; 4]> {
        let (a, b) = ((rnd() * 32.0) as usize, (rnd() * 32.0) as usize);
        let band = a.min(b)..=a.max(b);
        (0..32)
            .map(|i| {
                let on = match shape {
                    0 => i >= a,
                    1 => i <= a,
                    2 => band.contains(&i),
                    3 => !band.contains(&i),
                    _ => true,
                };
                [1.0, 1.0, 1.0, if on { 0.2 } else { 0.0 }]
            })
            .collect()
    }

    /// A random non-empty box of a level of `d` cells.
    fn random_region(d: [u32; 3], rnd: &mut impl FnMut() -> f32) -> CellBox {
        let lo = [0, 1, 2].map(|a| (rnd() * d[a] as f32) as u32 % d[a]);
        let hi =
            [0, 1, 2].map(|a| lo[a] + 1 + (rnd() * (d[a] - lo[a]) as f32) as u32 % (d[a] - lo[a]));
        CellBox::new(lo, hi)
    }

    /// The first cell (i, j, k of `region`, level coordinates) whose tag from `t`
    /// differs from the range test's ([`Relevance::tags`]), or a set bit past a row's
    /// cells; every word is set beforehand, so that a bit left unwritten shows.
    fn first_mismatch(
        t: &mut Tagger,
        p: &Pyramid,
        v: &Volume,
        rel: &Relevance,
        l: usize,
        region: CellBox,
    ) -> Option<[u32; 3]> {
        let (lo, hi) = (region.lo, region.hi);
        let [sx, sy, _] = region.size().map(|n| n as usize);
        let mut out = vec![!0u64; sy * words(sx)];
        for k in lo[2]..hi[2] {
            out.fill(!0);
            t.layer(k, &mut out);
            let want = rel.tags(
                p,
                v,
                l,
                &CellBox::new([lo[0], lo[1], k], [hi[0], hi[1], k + 1]),
            );
            for jj in 0..sy {
                for ii in 0..words(sx) * 64 {
                    let got = out[jj * words(sx) + ii / 64] >> (ii % 64) & 1 == 1;
                    if got != (ii < sx && want[jj * sx + ii]) {
                        return Some([lo[0] + ii as u32, lo[1] + jj as u32, k]);
                    }
                }
            }
        }
        None
    }

    #[test]
    fn layer_runs_visit_every_layer_once_with_its_pair() {
        for (layers, run_cells, paired) in
            [(1, 1, true), (7, 1, true), (7, 30, false), (9, 25, true)]
        {
            let (a_len, b_len) = (3, 2);
            let mut a = vec![u64::MAX; layers * a_len];
            let mut b = if paired {
                vec![u64::MAX; layers * b_len]
            } else {
                Vec::new()
            };
            let runs = std::sync::atomic::AtomicUsize::new(0);
            layer_runs(run_cells, &mut a, a_len, &mut b, b_len, 10, || {
                runs.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                |kk: usize, x: &mut [u64], y: &mut [u64]| {
                    assert!(x.iter().all(|&w| w == u64::MAX), "layer {kk} visited twice");
                    x.fill(kk as u64);
                    y.fill(kk as u64 + 100);
                }
            });
            for (kk, x) in a.chunks(a_len).enumerate() {
                assert!(
                    x.iter().all(|&w| w == kk as u64),
                    "{layers} {run_cells}: {a:?}"
                );
            }
            for (kk, y) in b.chunks(b_len).enumerate() {
                assert!(
                    y.iter().all(|&w| w == kk as u64 + 100),
                    "{layers} {run_cells}: {b:?}"
                );
            }
            let per = (run_cells / 10).clamp(1, layers);
            assert_eq!(runs.into_inner(), layers.div_ceil(per));
        }
    }

    proptest::proptest! {
        /// Tags made in runs of layers, each run by a tagger of its own that starts
        /// inside the region, equal one tagger's layer by layer.
        #[test]
        fn runs_of_layers_equal_one_pass(
            dims in (2usize..20, 2usize..20, 4usize..16),
            seed in 0u64..1_000_000,
            kind in 0u8..3,
        ) {
            let (v, p, rel, _) = random_case(dims, seed, kind, [2; 3], false, seed % 2 == 0);
            let rule = SampleRule::new(&rel);
            let l = p.levels.len() - 1;
            let region = CellBox::new([0; 3], p.levels[l].dims);
            let [sx, sy, _] = region.size().map(|n| n as usize);
            let len = words(sx) * sy;
            let tagger = || Tagger::new(&p, &v, &rel, &rule, None, l, region);
            let mut whole = vec![0u64; len * region.size()[2] as usize];
            let mut t = tagger();
            for (kk, layer) in whole.chunks_mut(len).enumerate() {
                t.layer(kk as u32, layer);
            }
            for run_cells in [1, sx * sy * 3] {
                let mut runs = vec![0u64; whole.len()];
                layer_runs(run_cells, &mut runs, len, &mut [], 0, sx * sy, || {
                    let mut t = tagger();
                    move |kk: usize, layer: &mut [u64], _: &mut [u64]| t.layer(kk as u32, layer)
                });
                proptest::prop_assert_eq!(&runs, &whole);
            }
        }

        /// Sparse data (a few small blobs of random values in a volume of zeros, whose
        /// stored cells are mostly irrelevant): the bit path's tags equal the range
        /// test's for any region, on u8, u16 and f32, with a threshold, a band or all but
        /// a band.
        #[test]
        fn sparse_bit_path_equals_the_range_test(
            dims in (9usize..90, 9usize..40, 9usize..24),
            seed in 0u64..1_000_000,
            kind in 0u8..3,
            shape in 0u8..4,
            blobs in 1usize..6,
        ) {
            let mut rng = Lcg::new(seed);
            let mut rnd = move || rng.unit();
            let d = [dims.0, dims.1, dims.2];
            let mut values = vec![0f32; d.iter().product()];
            // One sample at the top of the range, so that the colormap's domain is fixed.
            values[0] = 250.0;
            for _ in 0..blobs {
                let lo = d.map(|n| (rnd() * n as f32) as usize % n);
                let hi: [usize; 3] = std::array::from_fn(|a| (lo[a] + 1 + (rnd() * 3.0) as usize).min(d[a]));
                for z in lo[2]..hi[2] {
                    for y in lo[1]..hi[1] {
                        for x in lo[0]..hi[0] {
                            values[x + d[0] * (y + d[1] * z)] = (rnd() * 250.0).round();
                        }
                    }
                }
            }
            let data = match kind {
                0 => VoxelData::U8(values.iter().map(|&x| x as u8).collect()),
                1 => VoxelData::U16(values.iter().map(|&x| (x * 200.0) as u16).collect()),
                _ => VoxelData::F32(values),
            };
            let v = Volume::new(d, [1.0; 3], data).unwrap();
            let p = Pyramid::build(&v, PyramidOptions::default(), &|_, _| {}).unwrap();
            proptest::prop_assume!(!p.finest().is_stored());
            let table = shaped_table(shape, &mut rnd);
            let (lo, hi) = v.range();
            let tf = TransferFunction::from_table((lo, hi), table, Interpolation::Linear);
            let rel = Relevance::new(&tf, &p, v.spacing(), 0.03);
            let rule = SampleRule::new(&rel);
            proptest::prop_assert!(rule.gaps.is_some(), "two runs at most");
            let l = p.levels.len() - 1;
            for _ in 0..4 {
                let region = random_region(p.levels[l].dims, &mut rnd);
                let mut t = Tagger::new(&p, &v, &rel, &rule, None, l, region);
                let bad = first_mismatch(&mut t, &p, &v, &rel, l, region);
                proptest::prop_assert_eq!(bad, None, "region {:?}", region);
            }
        }

        /// The bit path (at most two runs of irrelevant codes: a threshold, a band, all
        /// but a band, or none) equals the range test at the finest level for any region,
        /// on u8, u16 and f32 (whose samples the pyramid quantises), region by region and
        /// by slabs ([`SlabTags`]; rows of several words, stored scales that do not
        /// divide 64).
        #[test]
        fn bit_path_equals_the_range_test(
            dims in (2usize..150, 2usize..20, 2usize..10),
            seed in 0u64..1_000_000,
            kind in 0u8..3,
            shape in 0u8..5,
            factor in proptest::sample::select(vec![[2, 2, 2], [3, 2, 2], [2, 3, 2], [2, 2, 3]]),
        ) {
            let (v, p, _, mut rnd) = random_case(dims, seed, kind, factor, false, false);
            let table = shaped_table(shape, &mut rnd);
            let (lo, hi) = v.range();
            let tf = TransferFunction::from_table((lo, hi.max(lo + 1.0)), table, Interpolation::Linear);
            let rel = Relevance::new(&tf, &p, v.spacing(), 0.03);
            let rule = SampleRule::new(&rel);
            proptest::prop_assert!(rule.gaps.is_some(), "two runs at most");
            let l = p.levels.len() - 1;
            let region = random_region(p.levels[l].dims, &mut rnd);
            let gaps = rule.gaps.as_deref().expect("checked");
            // Whatever the density (`amr::slabs::MIN_DENSITY` gates them in builds). A
            // volume too thin for a second level has its finest level stored: no slabs
            // then (and the tagger reads the stored entries).
            let slabs = SlabTags::new(&p, &v, &rel, gaps);
            proptest::prop_assert_eq!(slabs.is_some(), !p.finest().is_stored());
            for by_slabs in std::iter::once(None).chain(slabs.as_ref().map(Some)) {
                let mut t = Tagger::new(&p, &v, &rel, &rule, by_slabs, l, region);
                let bad = first_mismatch(&mut t, &p, &v, &rel, l, region);
                proptest::prop_assert_eq!(bad, None, "slabs {}", by_slabs.is_some());
            }
        }

        /// f32 samples on and next to the edges of the runs of irrelevant codes (a
        /// sample's codes are floor..=ceil of its position on the code scale): the bit
        /// path and the labels equal the range test there, where rounding decides.
        #[test]
        fn f32_bit_path_equals_the_range_test_at_code_edges(
            dims in (2usize..70, 2usize..12, 2usize..8),
            seed in 0u64..1_000_000,
            shape in proptest::sample::select(vec![0u8, 2, 3]),
        ) {
            let mut rng = Lcg::new(seed);
            let mut rnd = move || rng.unit();
            // Samples spanning exactly 0..=65535, so that the codes are the values.
            let top = 65535.0f32;
            let table = shaped_table(shape, &mut rnd);
            let tf = TransferFunction::from_table((0.0, top), table, Interpolation::Linear);
            let codec = Codec { offset: 0.0, scale: 1.0 };
            let edges: Vec<f32> = Relevance::for_codes(&tf, codec, 65535, [1.0; 3], 0.03)
                .gaps(MAX_GAPS)
                .unwrap_or_default()
                .iter()
                .flat_map(|g| [g[0] as f32, g[1] as f32])
                .collect();
            let n = dims.0 * dims.1 * dims.2;
            let mut data: Vec<f32> = (0..n)
                .map(|_| match edges.get((rnd() * edges.len() as f32) as usize) {
                    Some(&e) if rnd() < 0.8 => {
                        let d = [-1.0, -0.5, -0.25, 0.0, 0.25, 0.5, 1.0][(rnd() * 7.0) as usize % 7];
                        (e + d).clamp(0.0, top)
                    }
                    _ => rnd() * top,
                })
                .collect();
            (data[0], data[n - 1]) = (0.0, top);
            let v = Volume::new([dims.0, dims.1, dims.2], [1.0; 3], VoxelData::F32(data)).unwrap();
            let options = PyramidOptions { min_extent: 1, ..Default::default() };
            let p = Pyramid::build(&v, options, &|_, _| {}).unwrap();
            proptest::prop_assert_eq!(p.codec, codec);
            let rel = Relevance::new(&tf, &p, v.spacing(), 0.03);
            let bits = SampleRule::new(&rel);
            proptest::prop_assert!(bits.gaps.is_some(), "two runs at most");
            // Labels exist unless nearly every code is relevant (no gaps to label).
            let labels = SampleRule { gaps: None, ..SampleRule::new(&rel) };
            let gaps = bits.gaps.as_deref().unwrap_or_default();
            proptest::prop_assert!(labels.labels.is_some() || gaps.is_empty());
            let l = p.levels.len() - 1;
            let region = CellBox::new([0; 3], p.levels[l].dims);
            for (path, rule) in [("bits", &bits), ("labels", &labels)] {
                if rule.gaps.is_none() && rule.labels.is_none() {
                    continue;
                }
                let mut t = Tagger::new(&p, &v, &rel, rule, None, l, region);
                let bad = first_mismatch(&mut t, &p, &v, &rel, l, region);
                proptest::prop_assert_eq!(bad, None, "{}", path);
            }
        }

        /// A chunk-backed volume with a random part of its chunks held (whole, by faces
        /// or not at all): the finest level's bit and label paths, which copy the rows
        /// of held chunks and give the cells of incomplete chunks their fill, equal the
        /// range path's rule for that volume ([`Resident::cell_codes`]), on u8, u16 and
        /// f32 data, and read no sample of an absent chunk.
        #[test]
        fn chunk_backed_finest_tags_equal_the_range_path(
            dims in (2usize..70, 2usize..16, 2usize..10),
            chunk in (1usize..9, 1usize..9, 1usize..9),
            seed in 0u64..1_000_000,
            kind in 0u8..3,
            ramps in proptest::bool::ANY,
        ) {
            use crate::core::chunked::{ChunkSource, VolumeChunks};
            use std::sync::Arc;
            let (v, _, _, mut rnd) = random_case(dims, seed, kind, [2; 3], false, ramps);
            let src = VolumeChunks::new(&v, [chunk.0, chunk.1, chunk.2], "tags");
            let res = Arc::new(crate::core::resident::held_at_random(&src, &mut rnd));
            let rv = Volume::from_resident(res.clone(), src.world_from_voxel()).unwrap();
            let options = PyramidOptions { min_extent: 1, ..Default::default() };
            let p = Pyramid::build(&rv, options, &|_, _| {}).unwrap();
            let (lo, hi) = v.range();
            let table: Vec<[f32; 4]> = match ramps {
                // At most two runs: the bit path.
                true => shaped_table((rnd() * 4.0) as u8, &mut rnd),
                // Many runs: the labels.
                false => (0..32).map(|i| [1.0, 1.0, 1.0, if i % 3 == 1 { 0.2 } else { 0.0 }]).collect(),
            };
            let tf = TransferFunction::from_table((lo, hi.max(lo + 1.0)), table, Interpolation::Linear);
            let rel = Relevance::new(&tf, &p, rv.spacing(), 0.03);
            let rule = SampleRule::new(&rel);
            proptest::prop_assert_eq!(rule.gaps.is_some(), ramps);
            let l = p.levels.len() - 1;
            let region = random_region(p.levels[l].dims, &mut rnd);
            let mut t = Tagger::new(&p, &rv, &rel, &rule, None, l, region);
            proptest::prop_assert_eq!(first_mismatch(&mut t, &p, &rv, &rel, l, region), None);
            proptest::prop_assert_eq!(res.misses(), 0, "a sample of an absent chunk was read");
        }

        /// Label and bit tagging equal the range test at every level, stored or not,
        /// for any region and colormap, on u8, u16 and f32 data.
        #[test]
        fn layers_equal_the_range_test(
            dims in (2usize..20, 2usize..20, 2usize..12),
            seed in 0u64..1_000_000,
            kind in 0u8..3,
            nearest in proptest::bool::ANY,
            ramps in proptest::bool::ANY,
        ) {
            let (v, p, rel, mut rnd) = random_case(dims, seed, kind, [2; 3], nearest, ramps);
            let mut rule = SampleRule::new(&rel);
            proptest::prop_assert!(rule.labels.is_some());
            if seed % 2 == 0 {
                // The labels, whatever the colormap.
                rule.gaps = None;
            }
            for l in 0..p.levels.len() {
                let region = random_region(p.levels[l].dims, &mut rnd);
                let mut t = Tagger::new(&p, &v, &rel, &rule, None, l, region);
                let bad = first_mismatch(&mut t, &p, &v, &rel, l, region);
                proptest::prop_assert_eq!(bad, None, "level {}", l);
            }
        }

        /// A region's tags reduced from its tags one level finer, and boxes cut out of
        /// those, equal the range test at both levels.
        #[test]
        fn finer_layers_reduce_and_extract_to_the_range_test(
            dims in (3usize..150, 3usize..24, 3usize..12),
            seed in 0u64..1_000_000,
            kind in 0u8..3,
            factor in proptest::sample::select(vec![[2, 2, 2], [3, 2, 2], [2, 3, 4], [2, 2, 3]]),
            nearest in proptest::bool::ANY,
        ) {
            // u16 and f32, and factors other than 2 (the generic x reduction).
            let (v, p, rel, mut rnd) = random_case(dims, seed, kind, factor, nearest, seed % 3 == 0);
            let rule = SampleRule::new(&rel);
            let pick = |d: [u32; 3], rnd: &mut dyn FnMut() -> f32| {
                let lo = [0, 1, 2].map(|a| (rnd() * d[a] as f32) as u32 % d[a]);
                let hi = [0, 1, 2].map(|a| lo[a] + 1 + (rnd() * (d[a] - lo[a]) as f32) as u32 % (d[a] - lo[a]));
                (lo, hi)
            };
            for l in 0..p.levels.len() - 1 {
                let (level, next) = (&p.levels[l], &p.levels[l + 1]);
                let f: [u32; 3] = [0, 1, 2].map(|a| level.scale[a] / next.scale[a]);
                let (lo, hi) = pick(level.dims, &mut rnd);
                let region = CellBox::new(lo, hi);
                let child = CellBox::new(
                    [0, 1, 2].map(|a| lo[a] * f[a]),
                    [0, 1, 2].map(|a| (hi[a] * f[a]).min(next.dims[a])),
                );
                let layers = Layers::new(child, || {
                    let mut t = Tagger::new(&p, &v, &rel, &rule, None, l + 1, child);
                    move |k, out: &mut [u64]| t.layer(k, out)
                });
                let check = |b: &CellBox, l: usize, fill: &dyn Fn(u32, &mut [u64])| -> Result<(), proptest::test_runner::TestCaseError> {
                    let [sx, sy, _] = b.size().map(|n| n as usize);
                    let mut out = vec![!0u64; sy * words(sx)];
                    for k in b.lo[2]..b.hi[2] {
                        fill(k, &mut out);
                        let want = rel.tags(&p, &v, l, &CellBox::new([b.lo[0], b.lo[1], k], [b.hi[0], b.hi[1], k + 1]));
                        for jj in 0..sy {
                            for ii in 0..words(sx) * 64 {
                                let got = out[jj * words(sx) + ii / 64] >> (ii % 64) & 1 == 1;
                                let w = ii < sx && want[jj * sx + ii];
                                proptest::prop_assert_eq!(got, w, "level {} cell {} {} {}", l, ii, jj, k);
                            }
                        }
                    }
                    Ok(())
                };
                check(&region, l, &|k, out| layers.reduce(&region, f, k, out))?;
                let cd = child.size();
                let (slo, shi) = pick(cd, &mut rnd);
                let sub = CellBox::new(
                    [0, 1, 2].map(|a| child.lo[a] + slo[a]),
                    [0, 1, 2].map(|a| child.lo[a] + shi[a]),
                );
                check(&sub, l + 1, &|k, out| layers.extract(&sub, k, out))?;
            }
        }
    }
}
