//! The finest level's tags on the bit path, computed a slab at a time in address order.
//!
//! Tagging region by region reads each region's sample rows: on sparse and medium data
//! they are short (15–25 samples on vessels and brain) and a plane apart, so every row
//! costs a cache miss that no prefetcher sees coming, and the reads were most of a
//! colormap change. Here a slab is one layer of the finest stored level's cells, `s`
//! finest layers deep. Its relevant stored cells give each of its rows an x-extent (first
//! to last relevant cell); the samples under the extents are read plane by plane, rows in
//! ascending order, and the finest tags of the extents are kept. A cell outside every
//! extent lies in an irrelevant stored cell, whose window contains its own: it is
//! irrelevant, so the result is exact. Slabs are computed when a region first needs one
//! ([`SlabTags::layer`]), so subtrees reused from the previous colormap read nothing.

use super::tagging::{bits_at, outside_bits, prefetch, words};
use crate::core::brick::CellBox;
use crate::core::pyramid::{Codec, Level, Pyramid};
use crate::core::relevance::Relevance;
use crate::core::volume::Volume;
use std::sync::OnceLock;

/// [`super::density`] (the relevant fraction one level coarser than the finest stored
/// one, about twice the stored level's) from which slabs are used: extents waste little
/// when the stored cells are dense enough. Measured on the built-in data sets
/// (densities: neurons 0.011, vessels 0.059, molecule 0.21, brain 0.39): region by
/// region was faster on neurons and vessels, slabs on brain (colormap change 61 → 52 ms).
pub const MIN_DENSITY: f64 = 0.1;

/// The finest level's tags over the relevant cells of the finest stored level.
pub struct SlabTags<'a> {
    volume: &'a Volume,
    /// The codes of float samples.
    codec: Codec,
    relevance: &'a Relevance,
    /// The runs of irrelevant codes ([`super::tagging::SampleRule::gaps`]).
    gaps: &'a [[u16; 2]],
    /// The finest stored level, whose cells give the extents.
    stored: &'a Level,
    /// Finest cells per axis.
    cells: [usize; 3],
    slabs: Vec<OnceLock<Slab>>,
}

/// The tags of one slab: per row of stored cells, the words of its extent.
struct Slab {
    rows: Vec<Extent>,
    words: Vec<u64>,
}

/// The extent of one row of stored cells: absolute words `w0 .. w0 + n` of each of its
/// finest rows, row `(kk, jj)` (within the slab and the stored row) at `at + (kk · s + jj)
/// · n`, `s` the stored level's y scale. `n == 0`: no relevant cell.
#[derive(Clone, Copy, Default)]
struct Extent {
    w0: usize,
    n: usize,
    at: usize,
}

impl<'a> SlabTags<'a> {
    /// The slab tags of `volume` for runs `gaps`, when the finest level is not stored
    /// (otherwise the stored entries are cheaper to test).
    pub fn new(
        pyramid: &'a Pyramid,
        volume: &'a Volume,
        relevance: &'a Relevance,
        gaps: &'a [[u16; 2]],
    ) -> Option<Self> {
        if pyramid.finest().is_stored() {
            return None;
        }
        let stored = &pyramid.levels[super::finest_stored(pyramid)?];
        let cells = pyramid.finest().dims.map(|n| n as usize);
        let slabs = (0..stored.dims[2]).map(|_| OnceLock::new()).collect();
        Some(SlabTags {
            volume,
            codec: pyramid.codec,
            relevance,
            gaps,
            stored,
            cells,
            slabs,
        })
    }

    /// Writes the tags of finest layer `k` of `region` into `out`, as
    /// [`super::tagging::Tagger::layer`] does: `sy` rows of [`words`]`(sx)` words.
    pub fn layer(&self, region: &CellBox, k: u32, out: &mut [u64]) {
        let s = self.stored.scale.map(|v| v as usize);
        let (k, kz) = (k as usize, k as usize / s[2]);
        let slab = self.slabs[kz].get_or_init(|| self.slab(kz));
        let kk = k - kz * s[2];
        let sx = (region.hi[0] - region.lo[0]) as usize;
        let wx = words(sx);
        for (jj, o) in out.chunks_mut(wx).enumerate() {
            let j = region.lo[1] as usize + jj;
            let e = slab.rows[j / s[1]];
            if e.n == 0 {
                o.fill(0);
                continue;
            }
            let at = e.at + (kk * s[1] + j % s[1]) * e.n;
            bits_at(
                &slab.words[at..at + e.n],
                e.w0,
                region.lo[0] as usize,
                sx,
                o,
            );
        }
    }

    /// Computes slab `kz`: the extents of its stored rows, then their samples plane by
    /// plane (two planes of sample bits kept), each finest layer once both of its sample
    /// planes are read.
    fn slab(&self, kz: usize) -> Slab {
        let st = self.stored;
        let s = st.scale.map(|v| v as usize);
        let [cx, cy, cz] = self.cells;
        let mut rows = vec![Extent::default(); st.dims[1] as usize];
        let mut total = 0;
        for (jz, e) in rows.iter_mut().enumerate() {
            let start = st.index(0, jz as u32, kz as u32);
            let row = &st.minmax[start..start + st.dims[0] as usize];
            let Some(first) = row.iter().position(|&m| self.relevance.test(m)) else {
                continue;
            };
            let last = row
                .iter()
                .rposition(|&m| self.relevance.test(m))
                .unwrap_or(first);
            let (xa, xb) = (first * s[0], ((last + 1) * s[0]).min(cx));
            let w0 = xa / 64;
            *e = Extent {
                w0,
                n: xb.div_ceil(64) - w0,
                at: total,
            };
            total += e.n * s[1] * s[2];
        }
        let mut words = vec![0u64; total];
        if total == 0 {
            return Slab { rows, words };
        }
        // Sample bits of one plane: per extent, its sample rows (s + 1, the next
        // stored row's first one included), per gap, n + 1 words (bit 0 of the last is
        // the extent's last cell's right neighbour).
        let planes = self.gaps.len();
        let rows_of = |jz: usize| s[1].min(cy - jz * s[1]) + 1;
        let mut offsets = vec![0usize; rows.len()];
        let mut size = 0;
        for (jz, e) in rows.iter().enumerate().filter(|(_, e)| e.n > 0) {
            offsets[jz] = size;
            size += rows_of(jz) * planes * (e.n + 1);
        }
        let dims = self.volume.dims();
        let data = self.volume.data();
        let mut pair = [vec![0u64; size], vec![0u64; size]];
        let mut bytes = Vec::new();
        let plane = dims[0] * dims[1];
        let (z0, z1) = (kz * s[2], ((kz + 1) * s[2]).min(cz));
        for z in z0..=z1 {
            let cur = &mut pair[(z - z0) % 2];
            for (jz, e) in rows.iter().enumerate().filter(|(_, e)| e.n > 0) {
                let x0 = e.w0 * 64;
                let n = (64 * e.n + 1).min(dims[0] - x0);
                bytes.resize(n, 0);
                let w = e.n + 1;
                for yy in 0..rows_of(jz) {
                    let start = self.volume.index(x0, jz * s[1] + yy, z);
                    // The rows of one plane are ascending but of uneven lengths and
                    // gaps, which the hardware prefetchers follow badly: ask for the
                    // next plane's row now, a plane's work ahead.
                    if z < z1 {
                        prefetch(data, start + plane, n);
                    }
                    for (g, &gap) in self.gaps.iter().enumerate() {
                        let at = offsets[jz] + (yy * planes + g) * w;
                        outside_bits(
                            data,
                            self.codec,
                            start,
                            gap,
                            &mut bytes,
                            &mut cur[at..at + w],
                        );
                    }
                }
            }
            if z == z0 {
                continue;
            }
            // Finest layer z - 1 from sample planes z - 1 and z.
            let kk = z - 1 - z0;
            let (a, b) = (&pair[(z - 1 - z0) % 2], &pair[(z - z0) % 2]);
            for (jz, e) in rows.iter().enumerate().filter(|(_, e)| e.n > 0) {
                let w = e.n + 1;
                for jj in 0..rows_of(jz) - 1 {
                    let o = e.at + (kk * s[1] + jj) * e.n;
                    let out = &mut words[o..o + e.n];
                    out.fill(!0);
                    for g in 0..planes {
                        let at = |yy: usize| offsets[jz] + (yy * planes + g) * w;
                        let (r0, r1) = (at(jj), at(jj + 1));
                        let v = |i: usize| a[r0 + i] | a[r1 + i] | b[r0 + i] | b[r1 + i];
                        for (i, t) in out.iter_mut().enumerate() {
                            let (here, next) = (v(i), v(i + 1));
                            // Sample i or i + 1: the word ORed with itself shifted down.
                            *t &= here | here >> 1 | next << 63;
                        }
                    }
                    // Cells past the level's end (the samples' last column) are not.
                    let end = 64 * (e.w0 + e.n);
                    if end > cx {
                        let keep = 64 - (end - cx);
                        out[e.n - 1] &= (1u64 << keep) - 1;
                    }
                }
            }
        }
        Slab { rows, words }
    }
}
