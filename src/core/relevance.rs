//! Relevance from opacity (SPEC §3): a cell is relevant when the largest opacity it can
//! produce, corrected from the reference distance to the cell's diagonal, exceeds
//! `alpha_thres`.
//!
//! The test is the same at every pyramid level (the stored range of a coarse cell is the
//! union of its finest cells' ranges, and the diagonal is always the finest cell's), so a
//! coarse cell is relevant iff some finest cell under it is.

use super::brick::CellBox;
use super::pyramid::{Codec, Pyramid};
use super::transfer::TransferFunction;
use super::volume::Volume;

/// The label of a relevant code in [`Relevance::sample_labels`].
pub const SAMPLE_RELEVANT: u16 = u16::MAX;

/// Default opacity threshold.
pub const DEFAULT_ALPHA_THRES: f32 = 0.03;

/// The relevance test for one colormap and volume spacing.
///
/// Codes are integers, so the exact range-max over `[lo, hi]` is the max over the unit
/// intervals `[c, c + 1]` inside it. A prefix count of relevant unit intervals (built
/// once per colormap, one O(1) range-max per code) turns each cell's test into two loads.
#[derive(Clone, Debug)]
pub struct Relevance {
    /// `relevant_units[c]`: relevant unit intervals among `[0,1] .. [c−1, c]`.
    relevant_units: Vec<u32>,
    /// `relevant_point[c]`: the value of code `c` alone is relevant.
    relevant_point: Vec<bool>,
}

impl Relevance {
    /// The test for `tf` on a pyramid of a volume with `spacing`.
    pub fn new(
        tf: &TransferFunction,
        pyramid: &Pyramid,
        spacing: [f32; 3],
        alpha_thres: f32,
    ) -> Self {
        let top = pyramid.levels[0]
            .minmax
            .iter()
            .map(|m| m[1])
            .max()
            .unwrap_or(0);
        Self::for_codes(tf, pyramid.codec, top, spacing, alpha_thres)
    }

    /// The test for `tf` on codes `0 ..= top` of `codec` (what [`Relevance::new`] takes
    /// from a pyramid; the chunk index gives them before any pyramid exists).
    pub fn for_codes(
        tf: &TransferFunction,
        codec: Codec,
        top: u16,
        spacing: [f32; 3],
        alpha_thres: f32,
    ) -> Self {
        let d = spacing.iter().map(|s| s * s).sum::<f32>().sqrt();
        let d0 = tf.unit_distance(spacing);
        let thres = tf.table_alpha_threshold(alpha_thres, d, d0);
        use rayon::prelude::*;
        let top = top as usize;
        // Per code: its value, and the unit interval above it, from each code's table
        // position computed once (values grow with codes, so positions do). The 65 536
        // codes of u16 and f32 data took 5 ms of every colormap change on one thread.
        // And its opacity, also once: each is an end of two intervals.
        let (at, alpha): (Vec<f32>, Vec<f32>) = (0..top + 1)
            .into_par_iter()
            .with_min_len(4096)
            .map(|c| {
                let x = tf.position(codec.value(c as u16));
                (x, tf.alpha_at_position(x))
            })
            .unzip();
        let relevant = |a: usize, b: usize| {
            tf.max_alpha_between_ends(at[a], at[b], [alpha[a], alpha[b]]) > thres
        };
        let (relevant_point, unit): (Vec<bool>, Vec<bool>) = (0..top + 1)
            .into_par_iter()
            .with_min_len(4096)
            .map(|c| (relevant(c, c), c < top && relevant(c, c + 1)))
            .unzip();
        let mut relevant_units = Vec::with_capacity(top + 1);
        let mut n = 0u32;
        relevant_units.push(0);
        for &u in &unit[..top] {
            n += u as u32;
            relevant_units.push(n);
        }
        Relevance {
            relevant_units,
            relevant_point,
        }
    }

    /// The test over a pyramid of tags ([`Pyramid::of_tags`]): a cell is relevant
    /// when its range holds code 1 (some finest cell under it is tagged).
    pub fn marks() -> Self {
        Relevance {
            relevant_units: vec![0, 1],
            relevant_point: vec![false, true],
        }
    }

    /// True when a cell with `[min, max]` codes is relevant.
    #[inline]
    pub fn test(&self, minmax: [u16; 2]) -> bool {
        let [lo, hi] = minmax.map(|c| c as usize);
        // Branch-free: a relevant value at `lo` makes the unit interval above it
        // relevant too, so for `lo < hi` the point test adds nothing, and for `lo == hi`
        // the unit count difference is 0.
        (self.relevant_units[hi] > self.relevant_units[lo]) | self.relevant_point[lo]
    }

    /// Where this test and `other` (built for the same pyramid) disagree, as prefix
    /// counts over codes: a cell whose `[min, max]` range holds no changed unit interval
    /// and no changed point has the same tag under both, and so does every cell whose
    /// range lies inside it.
    pub fn changes(&self, other: &Relevance) -> Option<Changes> {
        if self.relevant_units.len() != other.relevant_units.len() {
            return None;
        }
        let n = self.relevant_units.len();
        let mut units = Vec::with_capacity(n);
        let mut points = Vec::with_capacity(n + 1);
        let (mut u, mut p) = (0u32, 0u32);
        units.push(0);
        points.push(0);
        for c in 0..n {
            if c + 1 < n {
                let a = self.relevant_units[c + 1] - self.relevant_units[c];
                let b = other.relevant_units[c + 1] - other.relevant_units[c];
                u += (a != b) as u32;
                units.push(u);
            }
            p += (self.relevant_point[c] != other.relevant_point[c]) as u32;
            points.push(p);
        }
        Some(Changes { units, points })
    }

    /// Per-code labels for tagging cells straight from integer samples:
    /// `labels[c]` = [`SAMPLE_RELEVANT`] when the value of code `c` alone is relevant, else
    /// the number of relevant unit intervals below `c`. A cell (whose codes are exactly
    /// its samples', integer data) is irrelevant iff all its samples carry one label other
    /// than [`SAMPLE_RELEVANT`]: equal prefix counts mean no relevant unit interval
    /// between its min and max, and a relevant point at any sample makes the unit
    /// interval next to it relevant ([`TransferFunction::max_alpha`] over an interval is
    /// at least its ends'). `None` when the counts do not fit below the marker.
    pub fn sample_labels(&self) -> Option<Vec<u16>> {
        if *self.relevant_units.last()? as usize >= SAMPLE_RELEVANT as usize {
            return None;
        }
        Some(
            self.relevant_units
                .iter()
                .zip(&self.relevant_point)
                .map(|(&u, &p)| if p { SAMPLE_RELEVANT } else { u as u16 })
                .collect(),
        )
    }

    /// The maximal runs of codes `[a, b]` whose values and the unit intervals between
    /// them are all irrelevant, when there are at most `limit`: a cell is irrelevant
    /// iff its `[min, max]` lies inside one of them (the runs are disjoint, a relevant
    /// unit or point apart). `None` when there are more.
    pub fn gaps(&self, limit: usize) -> Option<Vec<[u16; 2]>> {
        let n = self.relevant_point.len();
        let unit = |c: usize| self.relevant_units[c + 1] > self.relevant_units[c];
        let mut gaps: Vec<[u16; 2]> = Vec::new();
        let mut c = 0;
        while c < n {
            if self.relevant_point[c] {
                c += 1;
                continue;
            }
            let a = c;
            while c + 1 < n && !unit(c) && !self.relevant_point[c + 1] {
                c += 1;
            }
            if gaps.len() == limit {
                return None;
            }
            gaps.push([a as u16, c as u16]);
            c += 1;
        }
        Some(gaps)
    }

    /// Tags of the cells of `region` (level coordinates) at level `l`, x fastest
    /// (levels that are not stored are read from `volume`'s samples).
    pub fn tags(
        &self,
        pyramid: &Pyramid,
        volume: &Volume,
        l: usize,
        region: &CellBox,
    ) -> Vec<bool> {
        pyramid
            .cells(volume, l, region)
            .iter()
            .map(|&m| self.test(m))
            .collect()
    }

    /// Relevance of every cell of level `l`, in parallel over z-layers (statistics and
    /// tests; the colormap-change path never calls this on the finest level).
    pub fn all(&self, pyramid: &Pyramid, volume: &Volume, l: usize) -> Vec<bool> {
        use rayon::prelude::*;
        let level = &pyramid.levels[l];
        if level.is_stored() {
            return level.minmax.par_iter().map(|&m| self.test(m)).collect();
        }
        let d = level.dims;
        let layers: Vec<Vec<bool>> = (0..d[2])
            .into_par_iter()
            .map(|k| {
                self.tags(
                    pyramid,
                    volume,
                    l,
                    &CellBox::new([0, 0, k], [d[0], d[1], k + 1]),
                )
            })
            .collect();
        layers.concat()
    }
}

/// Where two relevance tests differ ([`Relevance::changes`]).
#[derive(Clone, Debug)]
pub struct Changes {
    /// `units[c]`: changed unit intervals among `[0,1] .. [c−1, c]`.
    units: Vec<u32>,
    /// `points[c]`: changed points among codes `0 .. c−1`.
    points: Vec<u32>,
}

impl Changes {
    /// True when some cell with a range inside `[lo, hi]` may have changed its tag.
    #[inline]
    pub fn affects(&self, [lo, hi]: [u16; 2]) -> bool {
        let (lo, hi) = (lo as usize, hi as usize);
        self.units[hi] > self.units[lo] || self.points[hi + 1] > self.points[lo]
    }

    /// True when nothing changed at all.
    pub fn is_empty(&self) -> bool {
        self.units.last() == Some(&0) && self.points.last() == Some(&0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::pyramid::PyramidOptions;
    use crate::core::transfer::Interpolation;
    use crate::core::{Volume, VoxelData};

    #[test]
    fn prefix_test_equals_direct_range_max() {
        let mut rng = crate::core::test_rng::Lcg::new(3);
        let mut rnd = move || rng.unit();
        for ty in 0..2 {
            let n = 9 * 9 * 9;
            let data = if ty == 0 {
                VoxelData::U8((0..n).map(|_| (rnd() * 255.0) as u8).collect())
            } else {
                VoxelData::F32((0..n).map(|_| rnd() * 40.0 - 7.0).collect())
            };
            let v = Volume::new([9, 9, 9], [1.0, 2.0, 0.5], data).unwrap();
            let pyr = Pyramid::build(
                &v,
                PyramidOptions {
                    min_extent: 1,
                    ..Default::default()
                },
                &|_, _| {},
            )
            .unwrap();
            for interp in [Interpolation::Linear, Interpolation::Nearest] {
                let table: Vec<[f32; 4]> = (0..64)
                    .map(|_| [1.0, 1.0, 1.0, if rnd() < 0.7 { 0.0 } else { rnd() * 0.2 }])
                    .collect();
                let (lo, hi) = v.range();
                let tf = TransferFunction::from_table((lo + 3.0, hi - 5.0), table, interp);
                let rel = Relevance::new(&tf, &pyr, v.spacing(), 0.03);
                let d = (1.0f32 + 4.0 + 0.25).sqrt();
                let thres = tf.table_alpha_threshold(0.03, d, tf.unit_distance(v.spacing()));
                let top = pyr.levels[0].minmax[0][1] as f32;
                let mut relevant = 0;
                for _ in 0..5000 {
                    let a = (rnd() * top) as u16;
                    let b = a
                        + ((rnd() * (top - a as f32)) as u16).min(if rnd() < 0.3 {
                            0
                        } else {
                            u16::MAX
                        });
                    let direct = tf.max_alpha(pyr.codec.value(a), pyr.codec.value(b)) > thres;
                    assert_eq!(rel.test([a, b]), direct, "type {ty} {interp:?} [{a}, {b}]");
                    relevant += direct as u32;
                }
                assert!(relevant > 100 && relevant < 4900, "vacuous: {relevant}");
            }
        }
    }

    #[test]
    fn gaps_give_the_range_test() {
        let mut rng = crate::core::test_rng::Lcg::new(11);
        let mut rnd = move || rng.unit();
        let v = Volume::new(
            [4, 4, 4],
            [1.0; 3],
            VoxelData::U8((0..64).map(|i| (i * 4) as u8).collect()),
        )
        .unwrap();
        let pyr = Pyramid::build(&v, PyramidOptions::default(), &|_, _| {}).unwrap();
        let mut checked = 0;
        for case in 0..200 {
            // Ramps and spikes: a few runs of visible entries, some one entry wide.
            let mut table = vec![[1.0, 1.0, 1.0, 0.0f32]; 48];
            for _ in 0..1 + case % 4 {
                let at = (rnd() * 48.0) as usize;
                let len = if rnd() < 0.3 {
                    1
                } else {
                    1 + (rnd() * 10.0) as usize
                };
                for e in &mut table[at..(at + len).min(48)] {
                    e[3] = 0.05 + rnd() * 0.3;
                }
            }
            let interp = if case % 2 == 0 {
                Interpolation::Linear
            } else {
                Interpolation::Nearest
            };
            let tf = TransferFunction::from_table((0.0, 252.0), table, interp);
            let rel = Relevance::new(&tf, &pyr, v.spacing(), 0.03);
            let Some(gaps) = rel.gaps(16) else { continue };
            checked += 1;
            let top = rel.relevant_point.len() as u16;
            for lo in 0..top {
                for hi in lo..top {
                    let inside = gaps.iter().any(|g| g[0] <= lo && hi <= g[1]);
                    assert_eq!(
                        !inside,
                        rel.test([lo, hi]),
                        "case {case} [{lo}, {hi}] {gaps:?}"
                    );
                }
            }
        }
        assert!(checked > 150, "vacuous: {checked} cases");
        // Marks: code 0 alone is irrelevant; a limit below the count gives none.
        assert_eq!(Relevance::marks().gaps(1), Some(vec![[0, 0]]));
        assert!(Relevance::marks().gaps(0).is_none());
    }
}
