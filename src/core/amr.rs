//! The AMR hierarchy by Berger–Rigoutsos signature clustering (SPEC §4.1).
//!
//! The domain is clustered at the coarsest pyramid level; every accepted box is mapped
//! to the next finer level and clustered again inside itself, down to the finest level,
//! whose accepted boxes are the bricks. Relevance is only ever evaluated inside the boxes
//! accepted one level up, which keeps a colormap change cheap on sparse data.
//!
//! Cut selection is the variant we call **sparsevol-1** (libraries differ, so the tests
//! pin this one):
//! - a cut at plane `p` of a box of length `n` on an axis is admissible iff
//!   `m ≤ p ≤ n − m` (both halves keep at least `m` cells);
//! - holes first: a zero of a signature strictly inside the box; the admissible cut
//!   next to a zero plane that is nearest the box centre wins (ties: lower axis);
//! - else inflections: a sign change of the Laplacian `Δ(i) = Σ(i−1) − 2Σ(i) + Σ(i+1)`
//!   between `i` and `i+1` (for `1 ≤ i`, `i + 1 ≤ n − 2`) proposes the cut `p = i + 1`
//!   with strength `|Δ(i+1) − Δ(i)|`; the strongest admissible one over all three axes
//!   wins, ties to the one nearest the centre, then the lower axis. Unlike AMReX, no
//!   crossings are ignored for being near an end or weak: admissibility alone filters;
//! - else bisect the longest axis (ties: lower axis), if admissible; else accept.

use std::collections::HashMap;
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use super::brick::{Brick, BrickTree, CellBox, Node};
use super::cost::BoxCost;
use super::pack::{AtlasLayout, PackOptions};
use super::pyramid::{Level, Pyramid};
use super::relevance::{Changes, Relevance};
use super::volume::Volume;

mod pairs;
pub mod slabs;
pub mod tagging;

/// Clustering parameters.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct AmrOptions {
    /// Accept a box when tagged cells / cells ≥ this (η).
    pub efficiency: f32,
    /// Minimum extent `m` of a box side created by a cut, in cells of the level (cost
    /// mode doubles it on dense relevance, [`DENSE_FRACTION`]).
    pub min_extent: u32,
    /// The frame-cost model's weights. `None`: the seed's rule (accept at efficiency
    /// η). `Some`: a box is accepted when its cost as one brick is at most the cost of
    /// the best subdivision found under it (η is ignored), and a post-pass merges
    /// subtrees into their bounding box, then face-sharing pairs whose union is a box
    /// (kD siblings after legal rotations), while that lowers the cost.
    pub cost: Option<BoxCost>,
}

impl Default for AmrOptions {
    fn default() -> Self {
        AmrOptions {
            efficiency: 0.85,
            min_extent: 8,
            cost: None,
        }
    }
}

impl AmrOptions {
    /// Cost-model clustering with weights `w` and minimum cut extent `m` (`2m` where the
    /// relevance is dense, [`DENSE_FRACTION`]; [`AmrCounters::min_extent`] tells which).
    pub fn cost_model(w: BoxCost, m: u32) -> Self {
        AmrOptions {
            efficiency: 1.0,
            min_extent: m,
            cost: Some(w),
        }
    }
}

/// Efficiency η of the coarse levels in cost mode.
pub const COARSE_EFFICIENCY: f32 = 0.85;

/// [`density`] from which cost-model clustering doubles its minimum cut extent `m`.
/// Dense relevance makes large bricks; the thin cuts that `m` allows there seldom pay,
/// and searching them was most of a colormap change. Measured on the built-in data sets
/// (densities: neurons 0.011, vessels 0.059, molecule 0.21, brain 0.39), frames drawn
/// interleaved on lavapipe, as a fraction of the full volume's, with `m` 4 → 8: brain
/// 0.573 → 0.573, neurons 0.022 → 0.022, molecule 0.227 → 0.233, vessels 0.095 →
/// 0.114; brain's colormap change fell from 40.5 to 24.0 ms (threshold edit 52.4 →
/// 24.2 ms).
pub const DENSE_FRACTION: f64 = 0.3;

/// The relevant fraction of the cells one level coarser than the finest stored one
/// (every 13th cell tested, a stride unlikely to beat with a structure's period: enough
/// for an estimate, and cheap beside a small colormap edit), 0 without stored levels.
/// What the bricking's choices for dense data go by.
pub fn density(pyramid: &Pyramid, relevance: &Relevance) -> f64 {
    let Some(last) = finest_stored(pyramid) else {
        return 0.0;
    };
    let coarser = &pyramid.levels[last.saturating_sub(1)];
    let (tested, relevant) = coarser
        .minmax
        .iter()
        .step_by(13)
        .fold((0usize, 0usize), |(n, r), m| {
            (n + 1, r + relevance.test(*m) as usize)
        });
    relevant as f64 / tested.max(1) as f64
}

/// The index of the finest level with stored entries.
fn finest_stored(pyramid: &Pyramid) -> Option<usize> {
    pyramid.levels.iter().rposition(|l| !l.minmax.is_empty())
}

/// The options clustering runs with for `density`: the cost model's `m` doubled on
/// dense data ([`DENSE_FRACTION`]); the seed's rule as given.
fn effective(opts: AmrOptions, density: f64) -> AmrOptions {
    match opts.cost {
        Some(_) if density >= DENSE_FRACTION => AmrOptions {
            min_extent: opts.min_extent.saturating_mul(2),
            ..opts
        },
        _ => opts,
    }
}

/// What a cut chose and why (exposed for tests and diagnostics).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CutKind {
    Hole,
    Inflection,
    Bisect,
}

/// Counters of one clustering run.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct AmrCounters {
    /// Cells whose relevance was evaluated, over all levels.
    pub inspected_cells: u64,
    pub holes: u32,
    pub inflections: u32,
    pub bisections: u32,
    /// CPU milliseconds spent evaluating relevance (tagging), summed over threads.
    pub relevance_ms: f64,
    /// CPU milliseconds spent in signature clustering, summed over threads.
    pub cluster_ms: f64,
    /// Cells whose subtree was reused from the previous colormap (incremental path).
    pub reused_cells: u64,
    /// Merges of the cost post-pass: subtrees into their bounding box, then
    /// face-sharing pairs across a cut (module `pairs`).
    pub merges: u32,
    /// The minimum cut extent clustering ran with (cost mode doubles the given one on
    /// dense data, [`DENSE_FRACTION`]) and the [`density`] that decided it.
    pub min_extent: u32,
    pub density: f64,
    /// The inspected cells and times per pyramid level, coarsest first (levels past
    /// [`MAX_COUNTED_LEVELS`] add to the last); JSON lists the levels up to the finest
    /// one visited.
    #[serde(serialize_with = "visited_levels")]
    pub levels: [LevelCounters; MAX_COUNTED_LEVELS],
}

/// Levels [`AmrCounters::levels`] tells apart.
pub const MAX_COUNTED_LEVELS: usize = 16;

/// What clustering did at one pyramid level.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LevelCounters {
    pub inspected_cells: u64,
    /// CPU milliseconds of tagging at this level, summed over threads. A level read
    /// from the samples also tags the next level there (one read for both), so that
    /// level's time is its extraction only.
    pub relevance_ms: f64,
    /// CPU milliseconds of clustering at this level, summed over threads.
    pub cluster_ms: f64,
}

fn visited_levels<S: serde::Serializer>(
    levels: &[LevelCounters; MAX_COUNTED_LEVELS],
    s: S,
) -> std::result::Result<S::Ok, S::Error> {
    let used = levels
        .iter()
        .rposition(|l| *l != LevelCounters::default())
        .map_or(0, |i| i + 1);
    serde::Serialize::serialize(&levels[..used], s)
}

/// Tags of a region at one level, bit-packed twice: rows along x (for the y and z
/// signatures) and columns along y (for the x signatures), 2 bits per cell in all.
/// Berger–Rigoutsos recomputes the signatures of every box it visits; with both
/// packings every signature is a sum of masked popcounts, 64 cells a word. Regions at
/// most 64 cells wide (most of them on sparse data) keep no columns: their x signatures
/// are summed from the one-word rows in byte counters, which costs less than building
/// the columns did (vessels' threshold edit 567 → 495 M instructions).
pub struct TagGrid {
    pub region: CellBox,
    size: [usize; 3],
    /// Words per row (x) and per column (y).
    wx: usize,
    wy: usize,
    /// `rows[(j + sy·k)·wx + w]`: bit `i % 64` of word `i / 64` is the tag of (i, j, k)
    /// (relative coordinates).
    rows: Vec<u64>,
    /// `cols[(i + sx·k)·wy + w]`: bit `j % 64` of word `j / 64` is the tag of (i, j, k);
    /// empty when rows are one word (`wx == 1`).
    cols: Vec<u64>,
}

impl TagGrid {
    /// The grid of `region` (level coordinates); `fill(j, k, row)` writes the tags of
    /// row `(j, k)` (level coordinates), x fastest.
    pub fn from_rows(region: CellBox, fill: impl Fn(u32, u32, &mut [bool]) + Sync) -> Self {
        let [sx, sy, _] = region.size().map(|n| n as usize);
        let wx = tagging::words(sx);
        TagGrid::from_layers(region, || {
            let (mut row, mut bytes) = (vec![false; sx], vec![0u8; sx]);
            let fill = &fill;
            move |k, out: &mut [u64]| {
                for jj in 0..sy {
                    fill(region.lo[1] + jj as u32, k, &mut row);
                    for (b, &t) in bytes.iter_mut().zip(&row) {
                        *b = t as u8;
                    }
                    tagging::pack(&bytes, &mut out[jj * wx..(jj + 1) * wx]);
                }
            }
        })
    }

    /// The grid of `region` (level coordinates). Each run of consecutive layers
    /// ([`tagging::for_layer_runs`]) gets its own `fill = make()`; `fill(k, words)` writes
    /// layer `k` (level coordinates) as `sy` bit-packed rows of `⌈sx/64⌉` words (tail
    /// bits 0).
    pub fn from_layers<F: FnMut(u32, &mut [u64])>(
        region: CellBox,
        make: impl Fn() -> F + Sync,
    ) -> Self {
        let size = region.size().map(|n| n as usize);
        let [sx, sy, sz] = size;
        let (wx, wy) = (tagging::words(sx), tagging::words(sy));
        let mut rows = vec![0u64; wx * sy * sz];
        // Rows of one word count their x signatures from the rows ([`TagGrid::scan`]).
        let mut cols = if wx == 1 {
            Vec::new()
        } else {
            vec![0u64; wy * sx * sz]
        };
        tagging::for_layer_runs(&mut rows, wx * sy, &mut cols, wy * sx, sx * sy, || {
            let mut fill = make();
            move |kk: usize, layer: &mut [u64], cols_k: &mut [u64]| {
                fill(region.lo[2] + kk as u32, layer);
                if wx > 1 {
                    columns(layer, cols_k, [sx, sy]);
                }
            }
        });
        TagGrid {
            region,
            size,
            wx,
            wy,
            rows,
            cols,
        }
    }

    /// Tags in `b` (level coordinates inside the region).
    pub fn count(&self, b: &CellBox) -> u32 {
        let o = self.region.lo;
        let [x0, y0, z0] = [0, 1, 2].map(|a| (b.lo[a] - o[a]) as usize);
        let [x1, y1, z1] = [0, 1, 2].map(|a| (b.hi[a] - o[a]) as usize);
        let mut n = 0;
        for k in z0..z1 {
            for j in y0..y1 {
                n += tagging::ones(self.row(j, k), x0, x1);
            }
        }
        n
    }

    #[inline]
    fn row(&self, j: usize, k: usize) -> &[u64] {
        let at = (j + self.size[1] * k) * self.wx;
        &self.rows[at..at + self.wx]
    }

    #[inline]
    fn col(&self, i: usize, k: usize) -> &[u64] {
        let at = (i + self.size[0] * k) * self.wy;
        &self.cols[at..at + self.wy]
    }

    /// Signatures of `b` (number of tags per plane, per axis).
    fn signatures(&self, b: &CellBox) -> Signatures {
        self.scan(b, true)
    }

    /// [`TagGrid::signatures`]; without `with_x` the x signature is left empty (the
    /// column scan is skipped).
    fn scan(&self, b: &CellBox, with_x: bool) -> Signatures {
        #[cfg(target_arch = "x86_64")]
        if has_popcnt() {
            // SAFETY: the CPU has POPCNT.
            return unsafe { self.scan_popcnt(b, with_x) };
        }
        self.scan_with(b, with_x)
    }

    /// [`TagGrid::scan`] compiled with POPCNT.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "popcnt")]
    fn scan_popcnt(&self, b: &CellBox, with_x: bool) -> Signatures {
        self.scan_with(b, with_x)
    }

    #[inline(always)]
    fn scan_with(&self, b: &CellBox, with_x: bool) -> Signatures {
        let o = self.region.lo;
        let [x0, y0, z0] = [0, 1, 2].map(|a| (b.lo[a] - o[a]) as usize);
        let [x1, y1, z1] = [0, 1, 2].map(|a| (b.hi[a] - o[a]) as usize);
        let mut sig = [
            zeros(if with_x { x1 - x0 } else { 0 }),
            zeros(y1 - y0),
            zeros(z1 - z0),
        ];
        let (Some(xs), Some(ys)) = (tagging::BitSpan::new(x0, x1), tagging::BitSpan::new(y0, y1))
        else {
            return sig;
        };
        if self.wx == 1 {
            // One word a row: the x signature is the rows' sum bit by bit, 8 columns a
            // word of byte counters (flushed before they could overflow), with no
            // branch on the tags and no column grid.
            let (mask, sy) = (xs.ones_mask(), self.size[1]);
            let groups = if with_x { (x1 - x0).div_ceil(8) } else { 0 };
            let mut bytes = [0u64; 8];
            let mut pending = 0;
            let [sig_x, sig_y, sig_z] = &mut sig;
            for k in z0..z1 {
                let mut layer = 0;
                for (j, s) in (y0..y1).zip(sig_y.iter_mut()) {
                    let w = self.rows[j + sy * k] & mask;
                    let n = w.count_ones();
                    *s += n;
                    layer += n;
                    let w = w >> x0;
                    for (g, acc) in bytes[..groups].iter_mut().enumerate() {
                        *acc += spread8(w >> (8 * g));
                    }
                    pending += 1;
                    if pending == 255 {
                        flush_bytes(&mut bytes[..groups], sig_x);
                        pending = 0;
                    }
                }
                sig_z[k - z0] = layer;
            }
            flush_bytes(&mut bytes[..groups], sig_x);
            return sig;
        }
        for k in z0..z1 {
            let mut layer = 0;
            for (j, s) in (y0..y1).zip(sig[1].iter_mut()) {
                let n = xs.ones(self.row(j, k));
                *s += n;
                layer += n;
            }
            sig[2][k - z0] = layer;
            if with_x {
                for (i, s) in (x0..x1).zip(sig[0].iter_mut()) {
                    *s += ys.ones(self.col(i, k));
                }
            }
        }
        sig
    }

    /// Signatures of the two halves of `b` cut at plane `pos` on `axis`, given `sig`,
    /// those of `b`: on the cut axis they are parts of `sig`; on the others the smaller
    /// half is scanned and the larger one is `sig` minus it, computed in `sig`'s place.
    fn halves(&self, b: &CellBox, sig: Signatures, axis: usize, pos: u32) -> [Signatures; 2] {
        let p = (pos - b.lo[axis]) as usize;
        let (mut low, mut high) = (*b, *b);
        low.hi[axis] = pos;
        high.lo[axis] = pos;
        let low_is_small = low.volume() <= high.volume();
        let mut scanned = self.scan(if low_is_small { &low } else { &high }, axis != 0);
        let mut other = sig;
        let upper = other[axis].split_off(p);
        if low_is_small {
            scanned[axis] = std::mem::replace(&mut other[axis], upper);
        } else {
            scanned[axis] = upper;
        }
        for a in (0..3).filter(|&a| a != axis) {
            for (n, &m) in other[a].iter_mut().zip(&scanned[a]) {
                *n -= m;
            }
        }
        if low_is_small {
            [scanned, other]
        } else {
            [other, scanned]
        }
    }
}

/// The low 8 bits of `b` one to a byte: byte `i` is bit `i` (each byte's own bit,
/// masked out of a broadcast, carried to its top by adding 0x7F).
#[inline]
fn spread8(b: u64) -> u64 {
    const ONES: u64 = 0x0101_0101_0101_0101;
    let bit = ((b & 0xff) * ONES) & 0x8040_2010_0804_0201;
    (bit + 0x7f7f_7f7f_7f7f_7f7f) >> 7 & ONES
}

/// Adds byte counters (byte `i` of word `g` counts column `8g + i`) to `sig` and clears
/// them.
fn flush_bytes(bytes: &mut [u64], sig: &mut [u32]) {
    for (g, acc) in bytes.iter_mut().enumerate() {
        for (i, s) in sig.iter_mut().skip(8 * g).take(8).enumerate() {
            *s += (*acc >> (8 * i) & 0xff) as u32;
        }
        *acc = 0;
    }
}

/// Tags per plane of a box, per axis (x, y, z).
type Signatures = [Vec<u32>; 3];

/// `n` zeros from `malloc` and a fill rather than `vec![0; n]`'s `calloc`, which glibc
/// serves without its per-thread cache: the scans make three small vectors each, and
/// their allocations were a tenth of vessels' threshold edit.
#[allow(clippy::slow_vector_initialization)] // deliberately not calloc (above)
fn zeros(n: usize) -> Vec<u32> {
    let mut v = Vec::with_capacity(n);
    v.resize(n, 0);
    v
}

/// A lower bound on the cost under `w` of any set of disjoint bricks covering the tags
/// whose signatures are `sig` (0 without tags); `cell`: finest cells per level cell.
///
/// Weak: one brick per `per_brick` and the tagged cells. Strong (finest level only),
/// for `t` tags on `n` non-empty planes over the three axes: bricks of volumes `Vᵢ`
/// and sizes `xᵢ, yᵢ, zᵢ` cover every non-empty plane, so `Σ (xᵢ + yᵢ + zᵢ) ≥ n`
/// (widths `n / 2`); a box's surface is at least `6 V^(2/3)` (AM–GM), and `V^(2/3)` is
/// subadditive, so `Σ Sᵢ ≥ 6 t^(2/3)`; and with sides ≥ 1, `xy + yz + zx ≥ x + y + z`, so
/// `Σ Sᵢ ≥ 2n`. On brain's finest level this prunes most of the search (the width of
/// a split's halves already adds up to the box's own).
fn least_cover(w: &BoxCost, sig: &Signatures, cell: f64, strong: bool) -> f64 {
    let t: u64 = sig[0].iter().map(|&n| n as u64).sum();
    if t == 0 {
        return 0.0;
    }
    let cells = t as f64 * cell;
    let weak = w.per_brick + w.per_cell * cells;
    if !strong {
        return weak;
    }
    let planes = sig
        .iter()
        .map(|s| s.iter().filter(|&&n| n > 0).count())
        .sum::<usize>() as f64;
    weak + w.per_width * planes * 0.5 + w.per_area * (6.0 * cells.powf(2.0 / 3.0)).max(2.0 * planes)
}

/// True when the CPU has POPCNT. Tag signatures are popcounts and the x86-64 baseline
/// has no POPCNT instruction, so the signature scan is also compiled with it (brain's
/// colormap change ~5 % faster).
#[cfg(target_arch = "x86_64")]
#[inline]
fn has_popcnt() -> bool {
    std::is_x86_feature_detected!("popcnt")
}

/// The columns of one layer of bit-packed rows: bit `j` of column `i` is bit `i` of
/// row `j`, by 8 × 8 blocks (row r of a block in byte r of a word), so that the work
/// follows the layer's size (most grids are a few cells wide: 64 × 64 blocks moved
/// 33–54 times the cells on brain and vessels) and skips empty blocks.
fn columns(layer: &[u64], cols_k: &mut [u64], [sx, sy]: [usize; 2]) {
    let (wx, wy) = (tagging::words(sx), tagging::words(sy));
    for jb in (0..sy).step_by(8) {
        let rows = (sy - jb).min(8);
        for xb in 0..sx.div_ceil(8) {
            let (w, shift) = (xb / 8, 8 * (xb % 8));
            let mut m = 0u64;
            for r in 0..rows {
                m |= (layer[(jb + r) * wx + w] >> shift & 0xff) << (8 * r);
            }
            if m == 0 {
                continue;
            }
            let t = transpose8(m);
            for c in 0..(sx - 8 * xb).min(8) {
                cols_k[(8 * xb + c) * wy + jb / 64] |= (t >> (8 * c) & 0xff) << (jb % 64);
            }
        }
    }
}

/// The transpose of an 8 × 8 bit matrix held row r in byte r, bit c of a row its
/// column c (Hacker's Delight, 7–3).
#[inline]
fn transpose8(mut x: u64) -> u64 {
    let mut t = (x ^ (x >> 7)) & 0x00AA_00AA_00AA_00AA;
    x ^= t ^ (t << 7);
    t = (x ^ (x >> 14)) & 0x0000_CCCC_0000_CCCC;
    x ^= t ^ (t << 14);
    t = (x ^ (x >> 28)) & 0x0000_0000_F0F0_F0F0;
    x ^ t ^ (t << 28)
}

/// Berger–Rigoutsos on one tag grid: the accepted boxes (level coordinates) as a kD tree
/// of cuts. `accept(tree, box)` makes the node of an accepted box.
pub struct Clusterer<'t> {
    pub opts: AmrOptions,
    pub grid: &'t TagGrid,
    pub counters: AmrCounters,
    /// Finest cells per cell of the grid's level, per axis (cost mode measures boxes in
    /// finest cells).
    pub scale: [u32; 3],
    /// Finest cells of the domain per axis (boxes at the upper border are partial).
    pub finest_dims: [u32; 3],
}

/// A kD tree over level coordinates, before mapping to the finest level.
#[derive(Clone, Debug, PartialEq)]
pub enum Cluster {
    Box(CellBox),
    Cut {
        axis: u8,
        pos: u32,
        kind: CutKind,
        low: Box<Cluster>,
        high: Box<Cluster>,
    },
}

impl Cluster {
    /// The accepted boxes, low side first.
    pub fn boxes(&self) -> Vec<CellBox> {
        let mut out = Vec::new();
        fn walk(c: &Cluster, out: &mut Vec<CellBox>) {
            match c {
                Cluster::Box(b) => out.push(*b),
                Cluster::Cut { low, high, .. } => {
                    walk(low, out);
                    walk(high, out);
                }
            }
        }
        walk(self, &mut out);
        out
    }
}

impl<'t> Clusterer<'t> {
    /// A clusterer of `grid` at a level with `scale` finest cells per cell.
    pub fn new(
        opts: AmrOptions,
        grid: &'t TagGrid,
        scale: [u32; 3],
        finest_dims: [u32; 3],
    ) -> Self {
        Clusterer {
            opts,
            grid,
            counters: AmrCounters::default(),
            scale,
            finest_dims,
        }
    }

    /// Clusters the tags of `b` (level coordinates inside the grid's region).
    pub fn cluster(&mut self, b: CellBox) -> Option<Cluster> {
        let sig = self.grid.signatures(&b);
        match self.opts.cost {
            Some(w) => self
                .cluster_cost(b, sig, &w, Some(f64::INFINITY))
                .map(|(c, _)| c),
            None => self.cluster_efficiency(b, sig),
        }
    }

    /// Cost-model clustering without pruning (the exhaustive search branch and bound
    /// must equal).
    #[cfg(test)]
    fn cluster_exhaustive(&mut self, b: CellBox, w: &BoxCost) -> Option<(Cluster, f64)> {
        let sig = self.grid.signatures(&b);
        self.cluster_cost(b, sig, w, None)
    }

    /// Size of a level box in finest cells.
    fn finest_size(&self, b: &CellBox) -> [u64; 3] {
        [0, 1, 2].map(|a| {
            let lo = (b.lo[a] * self.scale[a]).min(self.finest_dims[a]);
            let hi = (b.hi[a] * self.scale[a]).min(self.finest_dims[a]);
            (hi - lo) as u64
        })
    }

    /// The shrunk box of `b`'s tags (`sig`: `b`'s signatures), its signatures and its
    /// tag count. Empty planes at the ends go; the other axes' signatures are unchanged
    /// by removing planes without tags.
    fn shrink(b: &CellBox, mut sig: Signatures) -> Option<(CellBox, Signatures, u64)> {
        let mut lo = b.lo;
        let mut hi = b.hi;
        for a in 0..3 {
            let first = sig[a].iter().position(|&n| n > 0)?;
            let last = sig[a].iter().rposition(|&n| n > 0)?;
            lo[a] = b.lo[a] + first as u32;
            hi[a] = b.lo[a] + last as u32 + 1;
            sig[a].truncate(last + 1);
            sig[a].drain(..first);
        }
        let tagged: u64 = sig[0].iter().map(|&n| n as u64).sum();
        Some((CellBox::new(lo, hi), sig, tagged))
    }

    /// Cost-model clustering: the cheaper of the shrunk box as one brick and the best
    /// subdivision under the sparsevol-1 cut; returns the cluster and its cost. `sig`:
    /// the signatures of `b`.
    ///
    /// Branch and bound: with `limit`, the caller needs the exact answer only when it
    /// costs less than `limit` (any answer costing at least `limit` makes the caller
    /// keep its own box), so a subdivision is abandoned as soon as its lower bound
    /// reaches `min(accept, limit)`. Every answer below the limit is the exhaustive
    /// search's (`None`), and so is the result at the top, whose limit is infinite.
    fn cluster_cost(
        &mut self,
        b: CellBox,
        sig: Signatures,
        w: &BoxCost,
        limit: Option<f64>,
    ) -> Option<(Cluster, f64)> {
        let (bx, sig, _) = Self::shrink(&b, sig)?;
        let fsize = self.finest_size(&bx);
        let accept = w.of_size(fsize);
        let cell = self.scale.iter().map(|&f| f as f64).product::<f64>();
        // The least a brick set covering the tags can cost ([`least_cover`]); the
        // exhaustive search (no limit) takes the weak form, against which the proptest
        // checks the strong one.
        let strong = limit.is_some() && self.scale == [1; 3];
        let least = |sig: &Signatures| least_cover(w, sig, cell, strong);
        let bound = least(&sig) + w.per_brick;
        let m = self.opts.min_extent.max(1);
        let size = bx.size();
        let cap = limit.map_or(accept, |l| accept.min(l));
        let hopeless = limit.is_some() && bound >= cap;
        if bound >= accept || hopeless || size.iter().all(|&n| n < 2 * m) {
            return Some((Cluster::Box(bx), accept));
        }
        let trimmed: [&[u32]; 3] = [&sig[0], &sig[1], &sig[2]];
        let Some((axis, p, kind)) = choose_cut(&trimmed, m) else {
            return Some((Cluster::Box(bx), accept));
        };
        let pos = bx.lo[axis] + p;
        let (mut low, mut high) = (bx, bx);
        low.hi[axis] = pos;
        high.lo[axis] = pos;
        let [ls, hs] = self.grid.halves(&bx, sig, axis, pos);
        let high_least = least(&hs);
        let saved = self.counters;
        let l = self.cluster_cost(low, ls, w, limit.map(|_| cap - high_least));
        let lc = l.as_ref().map_or(0.0, |x| x.1);
        if limit.is_some() && lc + high_least >= cap {
            // The high half cannot make the subdivision pay: not searched.
            self.counters = saved;
            return Some((Cluster::Box(bx), accept));
        }
        let h = self.cluster_cost(high, hs, w, limit.map(|_| cap - lc));
        let split = lc + h.as_ref().map_or(0.0, |x| x.1);
        if split >= accept {
            // The subdivision does not pay: its cut counters go too.
            self.counters = saved;
            return Some((Cluster::Box(bx), accept));
        }
        match kind {
            CutKind::Hole => self.counters.holes += 1,
            CutKind::Inflection => self.counters.inflections += 1,
            CutKind::Bisect => self.counters.bisections += 1,
        }
        let c = match (l, h) {
            (Some(l), Some(h)) => Cluster::Cut {
                axis: axis as u8,
                pos,
                kind,
                low: Box::new(l.0),
                high: Box::new(h.0),
            },
            (Some(c), None) | (None, Some(c)) => c.0,
            (None, None) => return None,
        };
        Some((c, split))
    }

    /// The seed's rule: accept at efficiency η or when no admissible cut exists. `sig`:
    /// the signatures of `b`.
    fn cluster_efficiency(&mut self, b: CellBox, sig: Signatures) -> Option<Cluster> {
        let (bx, sig, tagged) = Self::shrink(&b, sig)?;
        let trimmed: [&[u32]; 3] = [&sig[0], &sig[1], &sig[2]];
        let m = self.opts.min_extent.max(1);
        let size = bx.size();
        let efficient = tagged as f64 >= self.opts.efficiency as f64 * bx.volume() as f64;
        if efficient || size.iter().all(|&n| n < 2 * m) {
            return Some(Cluster::Box(bx));
        }
        let Some((axis, p, kind)) = choose_cut(&trimmed, m) else {
            return Some(Cluster::Box(bx));
        };
        match kind {
            CutKind::Hole => self.counters.holes += 1,
            CutKind::Inflection => self.counters.inflections += 1,
            CutKind::Bisect => self.counters.bisections += 1,
        }
        let pos = bx.lo[axis] + p;
        let (mut low, mut high) = (bx, bx);
        low.hi[axis] = pos;
        high.lo[axis] = pos;
        let [ls, hs] = self.grid.halves(&bx, sig, axis, pos);
        match (
            self.cluster_efficiency(low, ls),
            self.cluster_efficiency(high, hs),
        ) {
            (Some(l), Some(h)) => Some(Cluster::Cut {
                axis: axis as u8,
                pos,
                kind,
                low: Box::new(l),
                high: Box::new(h),
            }),
            (Some(c), None) | (None, Some(c)) => Some(c),
            (None, None) => None,
        }
    }
}

/// The cut for signatures of a box that must be split, per the sparsevol-1 rules.
pub fn choose_cut(sig: &[&[u32]; 3], m: u32) -> Option<(usize, u32, CutKind)> {
    let admissible = |n: usize, p: usize| p >= m as usize && p + m as usize <= n;
    let centre_dist = |n: usize, p: usize| (2 * p).abs_diff(n);
    // Holes.
    let mut best: Option<(usize, usize, usize)> = None; // (dist, axis, p)
    for (a, s) in sig.iter().enumerate() {
        let n = s.len();
        for i in 1..n.saturating_sub(1) {
            if s[i] != 0 {
                continue;
            }
            for p in [i, i + 1] {
                if admissible(n, p) {
                    let d = centre_dist(n, p);
                    if best.is_none_or(|(bd, _, _)| d < bd) {
                        best = Some((d, a, p));
                    }
                }
            }
        }
    }
    if let Some((_, a, p)) = best {
        return Some((a, p as u32, CutKind::Hole));
    }
    // Inflections.
    let mut best: Option<(i64, usize, usize, usize)> = None; // (jump, dist, axis, p)
    for (a, s) in sig.iter().enumerate() {
        let n = s.len();
        if n < 4 {
            continue;
        }
        let lap = |i: usize| s[i - 1] as i64 - 2 * s[i] as i64 + s[i + 1] as i64;
        for i in 1..n - 2 {
            let (d0, d1) = (lap(i), lap(i + 1));
            if (d0 < 0 && d1 > 0) || (d0 > 0 && d1 < 0) {
                let p = i + 1;
                if !admissible(n, p) {
                    continue;
                }
                let jump = (d1 - d0).abs();
                let dist = centre_dist(n, p);
                let better = match best {
                    None => true,
                    Some((bj, bd, _, _)) => jump > bj || (jump == bj && dist < bd),
                };
                if better {
                    best = Some((jump, dist, a, p));
                }
            }
        }
    }
    if let Some((_, _, a, p)) = best {
        return Some((a, p as u32, CutKind::Inflection));
    }
    // Bisection of the longest axis.
    let a = (0..3).max_by_key(|&a| (sig[a].len(), std::cmp::Reverse(a)))?;
    let n = sig[a].len();
    admissible(n, n / 2).then_some((a, (n / 2) as u32, CutKind::Bisect))
}

/// The result of building a hierarchy.
pub struct AmrResult {
    pub tree: BrickTree,
    pub counters: AmrCounters,
}

impl std::ops::AddAssign for AmrCounters {
    fn add_assign(&mut self, o: Self) {
        self.inspected_cells += o.inspected_cells;
        self.holes += o.holes;
        self.inflections += o.inflections;
        self.bisections += o.bisections;
        self.relevance_ms += o.relevance_ms;
        self.cluster_ms += o.cluster_ms;
        self.reused_cells += o.reused_cells;
        self.merges += o.merges;
        // Set once per build, not summed.
        self.min_extent = self.min_extent.max(o.min_extent);
        self.density = self.density.max(o.density);
        for (a, b) in self.levels.iter_mut().zip(&o.levels) {
            a.inspected_cells += b.inspected_cells;
            a.relevance_ms += b.relevance_ms;
            a.cluster_ms += b.cluster_ms;
        }
    }
}

/// The hierarchy while it is built in parallel, before it is flattened into a tree.
/// Subtrees are shared (`Arc`) so that an [`AmrCache`] can hand them to the next
/// colormap's hierarchy unchanged.
#[derive(Debug, PartialEq)]
enum Sub {
    Leaf(CellBox),
    /// `region` (finest cells) refined at level `level`, where it is `key` (level
    /// cells): what [`AmrCache`] needs to reuse `child`.
    Nest {
        region: CellBox,
        level: u32,
        key: CellBox,
        child: Arc<Sub>,
    },
    Cut {
        axis: u8,
        pos: u32,
        low: Arc<Sub>,
        high: Arc<Sub>,
    },
}

/// The hierarchy of the previous colormap, kept so that the next colormap change
/// re-clusters only the boxes whose value range touches codes where relevance changed.
///
/// A subtree refined from box `key` at level `l` depends only on the tags of the cells
/// inside it, at levels `l` and finer; every such cell's `[min, max]` lies inside the
/// box's range. When no code in that range changed relevance, the subtree is exactly what
/// clustering from scratch would build, and it is reused whole.
#[derive(Default)]
pub struct AmrCache {
    state: Option<CacheState>,
    /// Keep nothing (a one-off build: the hierarchy's index is not built).
    one_shot: bool,
    /// The last bricks with their pack options and atlas layout: packing is a function
    /// of those two, so [`super::bricking::prepare_with`] reuses the layout when an edit
    /// leaves the bricks as they were (most opacity edits).
    pub(crate) packed: Option<(Vec<Brick>, PackOptions, AtlasLayout)>,
}

struct CacheState {
    relevance: Relevance,
    opts: AmrOptions,
    /// Identity of the pyramid: level dims and total bytes.
    pyramid: (Vec<[u32; 3]>, u64),
    root: Option<Arc<Sub>>,
    root_range: [u16; 2],
    entries: Entries,
}

/// Cached subtrees by (level, level box). The box's code range is computed when an
/// entry is looked up (same pyramid, same range), so that building from scratch never
/// pays for it.
/// Hashed with foldhash: SipHash's lookups and inserts were a fifth of what an edit that
/// reuses nothing spends beyond clustering from scratch.
type Entries = HashMap<(u32, CellBox), Arc<Sub>, foldhash::fast::FixedState>;

impl AmrCache {
    /// An empty cache (the first build clusters everything).
    pub fn new() -> Self {
        AmrCache::default()
    }

    /// A cache that keeps nothing, for a build that no colormap change follows: the
    /// index of reusable subtrees is neither built nor held (time and memory saved).
    pub fn one_shot() -> Self {
        AmrCache {
            state: None,
            one_shot: true,
            packed: None,
        }
    }

    /// Forgets the previous hierarchy.
    pub fn clear(&mut self) {
        self.state = None;
        self.packed = None;
    }

    /// True for a cache that keeps nothing ([`AmrCache::one_shot`]).
    pub(crate) fn is_one_shot(&self) -> bool {
        self.one_shot
    }

    /// The minimum cut extent the held hierarchy was clustered with (what a next build
    /// must also run with to reuse it); `None` when none is held.
    pub fn min_extent(&self) -> Option<u32> {
        self.state.as_ref().map(|s| s.opts.min_extent)
    }
}

fn pyramid_key(p: &Pyramid) -> (Vec<[u32; 3]>, u64) {
    (p.levels.iter().map(|l| l.dims).collect(), p.bytes())
}

fn same_opts(a: &AmrOptions, b: &AmrOptions) -> bool {
    a.efficiency == b.efficiency && a.min_extent == b.min_extent && a.cost == b.cost
}

/// What the parallel refinement reads: the pyramid, the test, the options, and what
/// may be reused.
struct Ctx<'a> {
    pyramid: &'a Pyramid,
    volume: &'a Volume,
    relevance: &'a Relevance,
    /// How the levels that are not stored are tagged from the samples.
    rule: &'a tagging::SampleRule,
    /// The finest level's tags by slabs (bit path on dense data only), made when the
    /// finest level is first tagged: an edit that re-tags none of it pays nothing.
    slabs: OnceLock<Option<slabs::SlabTags<'a>>>,
    density: f64,
    opts: AmrOptions,
    reuse: Option<(&'a CacheState, Changes)>,
}

impl<'a> Ctx<'a> {
    fn lookup(&self, l: u32, key: &CellBox, range: impl FnOnce() -> [u16; 2]) -> Option<Arc<Sub>> {
        let (state, changes) = self.reuse.as_ref()?;
        let sub = state.entries.get(&(l, *key))?;
        (!changes.affects(range())).then(|| sub.clone())
    }

    fn slabs(&self) -> Option<&slabs::SlabTags<'a>> {
        self.slabs
            .get_or_init(|| {
                let gaps = self.rule.gaps.as_deref()?;
                (self.density >= slabs::MIN_DENSITY).then_some(())?;
                slabs::SlabTags::new(self.pyramid, self.volume, self.relevance, gaps)
            })
            .as_ref()
    }
}

/// Builds the AMR hierarchy for a colormap's relevance over the pyramid. Independent
/// boxes are refined in parallel (rayon); the result does not depend on the thread count.
pub fn build(
    pyramid: &Pyramid,
    volume: &Volume,
    relevance: &Relevance,
    opts: AmrOptions,
) -> AmrResult {
    build_cached(pyramid, volume, relevance, opts, &mut AmrCache::one_shot())
}

/// [`build`] reusing the subtrees of `cache` (the previous colormap's hierarchy) that
/// no relevance change can reach; `cache` then holds this colormap's hierarchy. The
/// result equals [`build`]'s exactly.
pub fn build_cached(
    pyramid: &Pyramid,
    volume: &Volume,
    relevance: &Relevance,
    opts: AmrOptions,
    cache: &mut AmrCache,
) -> AmrResult {
    let coarsest = &pyramid.levels[0];
    let domain = CellBox::new([0; 3], coarsest.dims);
    let root_range = pyramid.range(volume, 0, &domain);
    let key = pyramid_key(pyramid);
    let density = density(pyramid, relevance);
    let opts = effective(opts, density);
    let prev = cache.state.take();
    let reuse = prev
        .as_ref()
        .filter(|s| same_opts(&s.opts, &opts) && s.pyramid == key)
        .and_then(|s| relevance.changes(&s.relevance).map(|c| (s, c)));
    let rule = tagging::SampleRule::new(relevance);
    let ctx = Ctx {
        pyramid,
        volume,
        relevance,
        rule: &rule,
        slabs: OnceLock::new(),
        density,
        opts,
        reuse,
    };
    let (sub, mut counters) = match &ctx.reuse {
        Some((s, c)) if s.root_range == root_range && !c.affects(root_range) => (
            s.root.clone(),
            AmrCounters {
                reused_cells: domain.volume(),
                ..Default::default()
            },
        ),
        _ => refine(&ctx, 0, domain, None),
    };
    counters.min_extent = opts.min_extent;
    counters.density = density;
    let mut tree = BrickTree {
        levels: pyramid.levels.len() as u32,
        ..Default::default()
    };
    drop(ctx);
    // The index for the next colormap is built, and the previous hierarchy freed, beside
    // the serial merge pass: on threshold edits, which reuse nothing, both were most of
    // what an edit spent beyond clustering from scratch.
    let keep = !cache.one_shot;
    let (entries, root) = rayon::join(
        || {
            drop(prev);
            let mut entries = Entries::default();
            if let Some(s) = sub.as_ref().filter(|_| keep) {
                collect_entries(s, &mut entries);
            }
            entries
        },
        || {
            sub.as_ref().map(|s| match &opts.cost {
                Some(w) => {
                    let (merged, _, _) = merge(s, w, &mut counters.merges);
                    let merged = pairs::merge_pairs(&merged, w, &mut counters.merges);
                    flatten(&merged, &mut tree)
                }
                None => flatten(s, &mut tree),
            })
        },
    );
    tree.root = root;
    if cache.one_shot {
        return AmrResult { tree, counters };
    }
    cache.state = Some(CacheState {
        relevance: relevance.clone(),
        opts,
        pyramid: key,
        root: sub,
        root_range,
        entries,
    });
    AmrResult { tree, counters }
}

/// Every nest of a hierarchy, by level and level box: the cache's entries.
fn collect_entries(s: &Arc<Sub>, out: &mut Entries) {
    match &**s {
        Sub::Leaf(_) => {}
        Sub::Nest {
            level, key, child, ..
        } => {
            out.insert((*level, *key), child.clone());
            collect_entries(child, out);
        }
        Sub::Cut { low, high, .. } => {
            collect_entries(low, out);
            collect_entries(high, out);
        }
    }
}

/// The cost post-pass: bottom up, a subtree whose bricks cost more than their bounding
/// box as one brick becomes that brick (kD siblings first, then their parents while the
/// cost falls). A subtree always lies inside the box it was cut or nested from, which no
/// other brick enters, so the bounding box keeps bricks disjoint and the order valid.
/// Returns the subtree, its bounding box and its cost.
fn merge(s: &Arc<Sub>, w: &BoxCost, merges: &mut u32) -> (Arc<Sub>, CellBox, f64) {
    match &**s {
        Sub::Leaf(b) => (s.clone(), *b, w.of(b)),
        Sub::Nest {
            region,
            level,
            key,
            child,
        } => {
            let (c, bb, cost) = merge(child, w, merges);
            if matches!(*c, Sub::Leaf(_)) {
                // A nest of one brick orders nothing.
                return (c, bb, cost);
            }
            if Arc::ptr_eq(&c, child) {
                return (s.clone(), bb, cost);
            }
            let n = Sub::Nest {
                region: *region,
                level: *level,
                key: *key,
                child: c,
            };
            (Arc::new(n), bb, cost)
        }
        Sub::Cut {
            axis,
            pos,
            low,
            high,
        } => {
            let (l, lb, lc) = merge(low, w, merges);
            let (h, hb, hc) = merge(high, w, merges);
            let bb = CellBox::new(
                [0, 1, 2].map(|a| lb.lo[a].min(hb.lo[a])),
                [0, 1, 2].map(|a| lb.hi[a].max(hb.hi[a])),
            );
            let whole = w.of(&bb);
            if whole < lc + hc {
                *merges += 1;
                return (Arc::new(Sub::Leaf(bb)), bb, whole);
            }
            let n = if Arc::ptr_eq(&l, low) && Arc::ptr_eq(&h, high) {
                s.clone()
            } else {
                Arc::new(Sub::Cut {
                    axis: *axis,
                    pos: *pos,
                    low: l,
                    high: h,
                })
            };
            (n, bb, lc + hc)
        }
    }
}

fn flatten(s: &Sub, tree: &mut BrickTree) -> u32 {
    match s {
        Sub::Leaf(b) => tree.push_leaf(*b),
        Sub::Nest { region, child, .. } => {
            let child = flatten(child, tree);
            tree.push(Node::Nest {
                region: *region,
                child,
            })
        }
        Sub::Cut {
            axis,
            pos,
            low,
            high,
        } => {
            let low = flatten(low, tree);
            let high = flatten(high, tree);
            tree.push(Node::Cut {
                axis: *axis,
                pos: *pos,
                low,
                high,
            })
        }
    }
}

/// Clusters `region` at level `l` and refines every accepted box at the finer levels.
/// `given`: tags at level `l` over a box containing `region`, when the level above
/// computed them (see [`tagging::Layers`]).
fn refine(
    ctx: &Ctx,
    l: usize,
    region: CellBox,
    given: Option<&tagging::Layers>,
) -> (Option<Arc<Sub>>, AmrCounters) {
    let pyramid = ctx.pyramid;
    let level = &pyramid.levels[l];
    let t = Instant::now();
    let tagger = |l: usize, region: CellBox| {
        let slabs = (l + 1 == pyramid.levels.len())
            .then(|| ctx.slabs())
            .flatten();
        tagging::Tagger::new(
            pyramid,
            ctx.volume,
            ctx.relevance,
            ctx.rule,
            slabs,
            l,
            region,
        )
    };
    // A level read from the samples tags its region at the next level instead, which
    // reads the same samples once for both levels.
    let finer = (!level.is_stored() && l + 1 < pyramid.levels.len()).then(|| {
        let next = &pyramid.levels[l + 1];
        let child = map_to_finer(level, next, &region);
        let layers = tagging::Layers::new(child, || {
            let mut t = tagger(l + 1, child);
            move |k, out: &mut [u64]| t.layer(k, out)
        });
        let f: [u32; 3] = [0, 1, 2].map(|a| level.scale[a] / next.scale[a]);
        (layers, f)
    });
    let grid = match (&finer, given) {
        (Some((layers, f)), _) => TagGrid::from_layers(region, || {
            |k, out: &mut [u64]| layers.reduce(&region, *f, k, out)
        }),
        (None, Some(layers)) => TagGrid::from_layers(region, || {
            |k, out: &mut [u64]| layers.extract(&region, k, out)
        }),
        (None, None) => TagGrid::from_layers(region, || {
            let mut t = tagger(l, region);
            move |k, out: &mut [u64]| t.layer(k, out)
        }),
    };
    let t1 = Instant::now();
    // Cost mode: coarse levels only narrow down where to look (the seed's rule, which
    // cuts eagerly and so inspects few cells); the finest level clusters by cost and the
    // merge post-pass undoes coarse cuts that do not pay.
    let opts = match ctx.opts.cost {
        Some(_) if l + 1 < pyramid.levels.len() => AmrOptions {
            efficiency: COARSE_EFFICIENCY,
            cost: None,
            ..ctx.opts
        },
        _ => ctx.opts,
    };
    let mut c = Clusterer::new(opts, &grid, level.scale, pyramid.finest().dims);
    let cluster = c.cluster(region);
    let mut counters = c.counters;
    let (tag_ms, cluster_ms) = (
        (t1 - t).as_secs_f64() * 1e3,
        t1.elapsed().as_secs_f64() * 1e3,
    );
    counters.inspected_cells += region.volume();
    counters.relevance_ms += tag_ms;
    counters.cluster_ms += cluster_ms;
    let at = &mut counters.levels[l.min(MAX_COUNTED_LEVELS - 1)];
    at.inspected_cells += region.volume();
    at.relevance_ms += tag_ms;
    at.cluster_ms += cluster_ms;
    drop(grid);
    let Some(cluster) = cluster else {
        return (None, counters);
    };
    let finer = finer.map(|(layers, _)| layers);
    let (sub, more) = descend(ctx, l, &cluster, finer.as_ref());
    counters += more;
    (sub, counters)
}

/// Turns a level's clustering into hierarchy nodes; the two sides of a cut, and so all
/// accepted boxes, are refined in parallel.
/// `finer`: the tags at level `l + 1` over the refined region, when computed.
fn descend(
    ctx: &Ctx,
    l: usize,
    cluster: &Cluster,
    finer: Option<&tagging::Layers>,
) -> (Option<Arc<Sub>>, AmrCounters) {
    let pyramid = ctx.pyramid;
    let level = &pyramid.levels[l];
    let finest = pyramid.finest();
    match cluster {
        Cluster::Box(b) => {
            let region = to_finest(level, finest, b);
            if l + 1 == pyramid.levels.len() {
                return (Some(Arc::new(Sub::Leaf(region))), AmrCounters::default());
            }
            let key = map_to_finer(level, &pyramid.levels[l + 1], b);
            // Tested by a range containing the box's, from stored entries: the exact
            // one of a level read from the samples reads them all, which on threshold
            // edits (every box affected) cost more than the reuse saved.
            let range = || pyramid.covering_range(ctx.volume, l, b);
            let (child, counters) = match ctx.lookup(l as u32 + 1, &key, range) {
                Some(sub) => (
                    Some(sub),
                    AmrCounters {
                        reused_cells: key.volume(),
                        ..Default::default()
                    },
                ),
                None => refine(ctx, l + 1, key, finer),
            };
            let nest = child.map(|child| {
                Arc::new(Sub::Nest {
                    region,
                    level: l as u32 + 1,
                    key,
                    child,
                })
            });
            (nest, counters)
        }
        Cluster::Cut {
            axis,
            pos,
            low,
            high,
            ..
        } => {
            let a = *axis as usize;
            let fpos = (pos * level.scale[a]).min(finest.dims[a]);
            let ((lo, mut counters), (hi, c2)) = rayon::join(
                || descend(ctx, l, low, finer),
                || descend(ctx, l, high, finer),
            );
            counters += c2;
            let sub = match (lo, hi) {
                (Some(low), Some(high)) => Some(Arc::new(Sub::Cut {
                    axis: *axis,
                    pos: fpos,
                    low,
                    high,
                })),
                (Some(n), None) | (None, Some(n)) => Some(n),
                (None, None) => None,
            };
            (sub, counters)
        }
    }
}

/// A box of `level` cells in the coordinates of the finer level `next`.
fn map_to_finer(level: &Level, next: &Level, b: &CellBox) -> CellBox {
    let f: [u32; 3] = [0, 1, 2].map(|a| level.scale[a] / next.scale[a]);
    CellBox::new(
        [0, 1, 2].map(|a| (b.lo[a] * f[a]).min(next.dims[a])),
        [0, 1, 2].map(|a| (b.hi[a] * f[a]).min(next.dims[a])),
    )
}

/// A box of `level` cells in finest-cell coordinates.
pub fn to_finest(level: &Level, finest: &Level, b: &CellBox) -> CellBox {
    CellBox::new(
        [0, 1, 2].map(|a| (b.lo[a] * level.scale[a]).min(finest.dims[a])),
        [0, 1, 2].map(|a| (b.hi[a] * level.scale[a]).min(finest.dims[a])),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::test_rng::Lcg;

    fn grid(dims: [u32; 3], mut tagged: impl FnMut(u32, u32, u32) -> bool) -> TagGrid {
        let mut tags = Vec::new();
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    tags.push(tagged(i, j, k));
                }
            }
        }
        let region = CellBox::new([0; 3], dims);
        TagGrid::from_rows(region, |j, k, row| {
            let start = (dims[0] * (j + dims[1] * k)) as usize;
            row.copy_from_slice(&tags[start..start + dims[0] as usize]);
        })
    }

    fn tag(g: &TagGrid, i: u32, j: u32, k: u32) -> bool {
        g.count(&CellBox::new([i, j, k], [i + 1, j + 1, k + 1])) == 1
    }

    fn run(g: &TagGrid, opts: AmrOptions) -> Option<Cluster> {
        let mut c = Clusterer::new(opts, g, [1; 3], g.region.hi);
        c.cluster(g.region)
    }

    #[test]
    fn two_separated_blobs_cut_at_the_hole() {
        let g = grid([40, 12, 12], |i, j, k| {
            let a = (2..10).contains(&i) && (2..10).contains(&j) && (2..10).contains(&k);
            let b = (25..35).contains(&i) && (1..9).contains(&j) && (3..11).contains(&k);
            a || b
        });
        let c = run(&g, AmrOptions::default()).unwrap();
        let Cluster::Cut { axis, kind, .. } = &c else {
            panic!("{c:?}")
        };
        assert_eq!((*axis, *kind), (0, CutKind::Hole));
        assert_eq!(
            c.boxes(),
            vec![
                CellBox::new([2, 2, 2], [10, 10, 10]),
                CellBox::new([25, 1, 3], [35, 9, 11])
            ]
        );
    }

    #[test]
    fn l_shape_cuts_at_the_inflection() {
        // Efficiency 3/4 < η; no holes; the signatures step at 16 on x and y.
        let g = grid([32, 32, 8], |i, j, _| i < 16 || j < 16);
        let c = run(&g, AmrOptions::default()).unwrap();
        let Cluster::Cut {
            axis, pos, kind, ..
        } = &c
        else {
            panic!("{c:?}")
        };
        // Equal jumps on x and y at equal distance from the centre: the lower axis wins.
        assert_eq!((*axis, *pos, *kind), (0, 16, CutKind::Inflection));
        assert_eq!(
            c.boxes(),
            vec![
                CellBox::new([0, 0, 0], [16, 32, 8]),
                CellBox::new([16, 0, 0], [32, 16, 8])
            ]
        );
    }

    #[test]
    fn full_box_is_accepted_whole() {
        let g = grid([30, 20, 10], |_, _, _| true);
        assert_eq!(
            run(&g, AmrOptions::default()),
            Some(Cluster::Box(CellBox::new([0; 3], [30, 20, 10])))
        );
        assert_eq!(
            run(&grid([5, 5, 5], |_, _, _| false), AmrOptions::default()),
            None
        );
    }

    #[test]
    fn box_thinner_than_m_is_never_split() {
        // Two blobs 6 cells apart on x: the box is 15 < 2m long, so no cut is admissible.
        let g = grid([15, 4, 4], |i, _, _| !(3..12).contains(&i));
        assert_eq!(
            run(&g, AmrOptions::default()),
            Some(Cluster::Box(CellBox::new([0; 3], [15, 4, 4])))
        );
        // With m = 2 the hole is cut.
        let c = run(
            &g,
            AmrOptions {
                min_extent: 2,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(
            c.boxes(),
            vec![
                CellBox::new([0; 3], [3, 4, 4]),
                CellBox::new([12, 0, 0], [15, 4, 4])
            ]
        );
    }

    #[test]
    fn bisection_when_no_hole_or_inflection() {
        // A diagonal line: signatures all 1, no holes, flat Laplacian.
        let g = grid([32, 32, 32], |i, j, k| i == j && j == k);
        let c = run(
            &g,
            AmrOptions {
                min_extent: 8,
                ..Default::default()
            },
        )
        .unwrap();
        let Cluster::Cut {
            axis, pos, kind, ..
        } = &c
        else {
            panic!()
        };
        assert_eq!((*axis, *pos, *kind), (0, 16, CutKind::Bisect));
        // Every tag is covered exactly once.
        let boxes = c.boxes();
        for t in 0..32 {
            assert_eq!(boxes.iter().filter(|b| b.contains([t, t, t])).count(), 1);
        }
    }

    #[test]
    fn spread8_puts_each_bit_in_its_byte() {
        for b in 0..256u64 {
            // Bits above the low 8 are ignored.
            let got = spread8(b | 0xabcd << 8);
            for i in 0..8 {
                assert_eq!(got >> (8 * i) & 0xff, b >> i & 1, "{b:#x} byte {i}");
            }
        }
    }

    #[test]
    fn transpose8_matches_naive() {
        let mut rng = Lcg::new(11);
        for _ in 0..100 {
            let s = rng.next();
            let t = transpose8(s);
            for r in 0..8 {
                for c in 0..8 {
                    assert_eq!(s >> (8 * r + c) & 1, t >> (8 * c + r) & 1, "{s:x} {r} {c}");
                }
            }
        }
    }

    #[test]
    fn table_signatures_equal_counted_ones() {
        let mut rng = Lcg::new(5);
        for round in 0..35 {
            // Rounds 30 and 31 span several words per row and several 64-row blocks;
            // the last three have rows of one word and several byte counters, dense
            // and with more than 255 rows in the whole grid (the counters' flush).
            let dims = match round {
                30 => [70, 130, 2],
                31 => [129, 64, 3],
                32 => [64, 40, 9],
                33 => [37, 30, 12],
                34 => [63, 17, 20],
                _ => [3 + round % 7, 2 + round % 5, 1 + round % 4],
            };
            // Sparse, medium and dense grids (empty 8 × 8 blocks are skipped).
            let density = if round >= 32 {
                15
            } else {
                [1, 6, 11][round as usize % 3]
            };
            let mut bits = Vec::new();
            let g = grid(dims, |_, _, _| {
                let t = (rng.next() >> 60) < density;
                bits.push(t);
                t
            });
            let at = |i: u32, j: u32, k: u32| bits[(i + dims[0] * (j + dims[1] * k)) as usize];
            for n in 0..21 {
                let st = rng.next();
                let r = |n: u32, s: u64| (s % n as u64) as u32;
                let lo = [0, 1, 2].map(|a| r(dims[a], st >> (a * 8)));
                let hi = [0, 1, 2].map(|a| lo[a] + 1 + r(dims[a] - lo[a], st >> (24 + a * 8)));
                // Twenty random boxes and the whole grid.
                let (lo, hi) = if n == 20 { ([0; 3], dims) } else { (lo, hi) };
                let b = CellBox::new(lo, hi);
                let sig = g.signatures(&b);
                let mut want = [0, 1, 2].map(|a| vec![0u32; b.size()[a] as usize]);
                let mut n = 0;
                for k in lo[2]..hi[2] {
                    for j in lo[1]..hi[1] {
                        for i in lo[0]..hi[0] {
                            if at(i, j, k) {
                                want[0][(i - lo[0]) as usize] += 1;
                                want[1][(j - lo[1]) as usize] += 1;
                                want[2][(k - lo[2]) as usize] += 1;
                                n += 1;
                            }
                        }
                    }
                }
                assert_eq!(sig, want, "{b:?} in {dims:?}");
                // The portable scan (CPUs without POPCNT) gives the same.
                assert_eq!(g.scan_with(&b, true), want, "{b:?} in {dims:?}");
                assert_eq!(g.count(&b), n);
                // Halves from the parent's signatures equal the halves scanned whole.
                for axis in 0..3 {
                    for pos in b.lo[axis] + 1..b.hi[axis] {
                        let (mut low, mut high) = (b, b);
                        low.hi[axis] = pos;
                        high.lo[axis] = pos;
                        let got = g.halves(&b, sig.clone(), axis, pos);
                        assert_eq!(got[0], g.signatures(&low), "{b:?} {axis} {pos}");
                        assert_eq!(got[1], g.signatures(&high), "{b:?} {axis} {pos}");
                    }
                }
            }
        }
    }

    proptest::proptest! {
        /// Any tag pattern: the accepted boxes are disjoint, cover every tag, hold no
        /// empty plane at their ends (they were shrunk), and every cut respects m.
        /// Branch and bound finds exactly the exhaustive search's clusters (and counts
        /// the same cuts) for any tags and weights.
        #[test]
        fn branch_and_bound_equals_exhaustive_search(
            dims in (1u32..24, 1u32..24, 1u32..12),
            density in 0.0f64..0.9,
            blobs in proptest::bool::ANY,
            seed in 0u64..1_000_000,
            m in 1u32..5,
            weights in (0.0f64..50.0, 0.0f64..5.0, 0.01f64..2.0, 0.0f64..1.0),
        ) {
            let mut rng = Lcg::new(seed);
            let mut rnd = move || rng.unit_f64();
            // Blobs: tags around a few centres, as structures give; else noise.
            let centres: Vec<[f64; 4]> = (0..3)
                .map(|_| [rnd() * dims.0 as f64, rnd() * dims.1 as f64, rnd() * dims.2 as f64, 1.0 + rnd() * 6.0])
                .collect();
            let g = grid([dims.0, dims.1, dims.2], |i, j, k| {
                let near = centres.iter().any(|c| {
                    let d = [i as f64 - c[0], j as f64 - c[1], k as f64 - c[2]];
                    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() < c[3]
                });
                if blobs { near && rnd() < 0.5 + density / 2.0 } else { rnd() < density }
            });
            let w = BoxCost { per_brick: weights.0, per_width: weights.1, per_cell: weights.2, per_area: weights.3 };
            let opts = AmrOptions::cost_model(w, m);
            let mut pruned = Clusterer::new(opts, &g, [1; 3], [dims.0, dims.1, dims.2]);
            let got = pruned.cluster(g.region);
            let mut full = Clusterer::new(opts, &g, [1; 3], [dims.0, dims.1, dims.2]);
            let want = full.cluster_exhaustive(g.region, &w).map(|(c, _)| c);
            proptest::prop_assert_eq!(got, want);
            let count = |c: &AmrCounters| (c.holes, c.inflections, c.bisections);
            proptest::prop_assert_eq!(count(&pruned.counters), count(&full.counters));
        }

        #[test]
        fn clustering_covers_every_tag_once(
            dims in (1u32..24, 1u32..24, 1u32..12),
            density in 0.0f64..0.6,
            seed in 0u64..1_000_000,
            m in 1u32..6,
            eff in 0.3f32..1.0,
        ) {
            let mut rng = Lcg::new(seed);
            let g = grid([dims.0, dims.1, dims.2], |_, _, _| rng.unit_f64() < density);
            let opts = AmrOptions { efficiency: eff, min_extent: m, cost: None };
            let Some(c) = run(&g, opts) else {
                proptest::prop_assert_eq!(g.count(&g.region), 0);
                return Ok(());
            };
            let boxes = c.boxes();
            for (i, a) in boxes.iter().enumerate() {
                for b in &boxes[i + 1..] {
                    proptest::prop_assert!(!a.intersects(b), "{:?} overlaps {:?}", a, b);
                }
                let sig = g.signatures(a);
                for s in &sig {
                    proptest::prop_assert!(s[0] > 0 && s[s.len() - 1] > 0, "box {:?} not shrunk", a);
                }
            }
            let mut n = 0;
            for k in 0..dims.2 {
                for j in 0..dims.1 {
                    for i in 0..dims.0 {
                        let t = tag(&g, i, j, k);
                        let hits = boxes.iter().filter(|b| b.contains([i, j, k])).count();
                        if t {
                            proptest::prop_assert_eq!(hits, 1);
                            n += 1;
                        }
                    }
                }
            }
            proptest::prop_assert!(n > 0);
            fn cuts_respect_m(c: &Cluster, m: u32, lo: [u32; 3], hi: [u32; 3]) -> bool {
                match c {
                    Cluster::Box(_) => true,
                    Cluster::Cut { axis, pos, low, high, .. } => {
                        let a = *axis as usize;
                        let ok = *pos >= lo[a] + m && *pos + m <= hi[a];
                        let (mut lh, mut hl) = (hi, lo);
                        lh[a] = *pos;
                        hl[a] = *pos;
                        ok && cuts_respect_m(low, m, lo, lh) && cuts_respect_m(high, m, hl, hi)
                    }
                }
            }
            proptest::prop_assert!(cuts_respect_m(&c, m, [0; 3], [dims.0, dims.1, dims.2]));
        }
    }
}
