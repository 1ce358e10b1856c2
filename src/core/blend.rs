//! Blend modes (SPEC §12): composite (emission–absorption), maximum and minimum
//! intensity projection, and the relevance colormap a MIP/minIP is bricked with.
//!
//! A MIP pixel shows `rgb(v_max)·α(v_max)` over the background with `α(v_max)`, where
//! `v_max` is the largest value met along the ray (no opacity correction: it is not a
//! path integral); minIP the same with the smallest value. A cell may be dropped when
//! its maximum lies below `v_vis`, the smallest value with `α(v) ≥ α_thres` (minIP:
//! when its minimum lies above the largest visible value).
//!
//! [`relevance_colormap`] expresses that rule as a derived step opacity table
//! (`α' = 1` for `v ≥ v_vis`, else 0; mirrored for minIP), so the existing relevance
//! test — the range-max of opacity over a cell's `[min, max]` — gives exactly
//! "`max ≥ v_vis`" and the bricking core stays as it is.

use super::transfer::{Interpolation, TransferFunction};

/// How the samples along a ray become a pixel (VTK's names: composite, maximum
/// intensity, minimum intensity).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Blend {
    /// Emission–absorption, back to front (SPEC §1).
    #[default]
    Composite,
    /// Maximum intensity projection: the colormap of the largest value along the ray.
    Mip,
    /// Minimum intensity projection: the colormap of the smallest value along the ray.
    Minip,
}

impl Blend {
    /// True for the projections (MIP and minIP), which show one value per pixel.
    pub fn is_projection(self) -> bool {
        self != Blend::Composite
    }
}

impl std::fmt::Display for Blend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Blend::Composite => "composite",
            Blend::Mip => "mip",
            Blend::Minip => "minip",
        })
    }
}

/// Where a projection's visible values begin (MIP) or end (minIP).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Visible {
    /// No value reaches the threshold: nothing is visible.
    Nothing,
    /// Every value is visible (the first entry (MIP) or last (minIP) is).
    Everything,
    /// MIP: the smallest visible value; minIP: the largest.
    From(f32),
}

/// Order-preserving map of finite f32 to integers (for bisection over floats).
fn key(x: f32) -> i64 {
    let b = x.to_bits() as i32;
    (if b < 0 { i32::MIN - b } else { b }) as i64
}

fn unkey(k: i64) -> f32 {
    let b = k as i32;
    f32::from_bits((if b < 0 { i32::MIN - b } else { b }) as u32)
}

/// Value of table entry `i`.
fn entry_value(tf: &TransferFunction, i: usize) -> f32 {
    let (lo, hi) = tf.domain();
    let n = tf.table().len() - 1;
    (lo as f64 + (hi as f64 - lo as f64) * i as f64 / n as f64) as f32
}

/// MIP: the smallest value `v` with `α(v) ≥ alpha_thres` (table opacity, as
/// [`TransferFunction::lookup`] gives it); minIP ([`Blend::Minip`]): the largest. For
/// [`Blend::Composite`] the answer is the MIP's.
pub fn visible_value(tf: &TransferFunction, blend: Blend, alpha_thres: f32) -> Visible {
    let table = tf.table();
    let n = table.len();
    let visible = |v: f32| tf.lookup(v)[3] >= alpha_thres;
    let minip = blend == Blend::Minip;
    // The first (last) entry at or above the threshold; the lookup between it and its
    // neighbour is monotone, so bisection over the floats between them finds the edge.
    let found = if minip {
        (0..n).rev().find(|&i| table[i][3] >= alpha_thres)
    } else {
        (0..n).find(|&i| table[i][3] >= alpha_thres)
    };
    let Some(i) = found else {
        return Visible::Nothing;
    };
    if (!minip && i == 0) || (minip && i == n - 1) {
        return Visible::Everything;
    }
    let other = if minip { i + 1 } else { i - 1 };
    // `inside` is visible, `outside` is not (checked; entry values are rounded).
    let (mut inside, mut outside) = (key(entry_value(tf, i)), key(entry_value(tf, other)));
    if !visible(unkey(inside)) {
        // Rounding put the entry's value just outside: step to the visible side.
        inside += if minip { -1 } else { 1 };
        if !visible(unkey(inside)) {
            return Visible::From(entry_value(tf, other));
        }
    }
    if visible(unkey(outside)) {
        // Conservative (keeps more cells): the neighbour's value itself.
        return Visible::From(unkey(outside));
    }
    while (inside - outside).abs() > 1 {
        let mid = outside + (inside - outside) / 2;
        if visible(unkey(mid)) {
            inside = mid;
        } else {
            outside = mid;
        }
    }
    Visible::From(unkey(inside))
}

/// The colormap relevance is computed with for `blend`: `tf` itself for composite;
/// for MIP a step opacity table, 1 from `v_vis` up and 0 below it (minIP: 1 up to the
/// largest visible value, 0 above), so that a cell is relevant exactly when its
/// maximum reaches `v_vis` (minIP: its minimum is at most the largest visible value).
/// Any threshold in `(0, 1)` on the step table gives the same test.
pub fn relevance_colormap(
    tf: &TransferFunction,
    blend: Blend,
    alpha_thres: f32,
) -> TransferFunction {
    let constant = |a: f32| {
        TransferFunction::from_table(
            (0.0, 1.0),
            vec![[0.0, 0.0, 0.0, a]; 2],
            Interpolation::Linear,
        )
    };
    if blend == Blend::Composite {
        return tf.clone();
    }
    match visible_value(tf, blend, alpha_thres) {
        Visible::Nothing => constant(0.0),
        Visible::Everything => constant(1.0),
        Visible::From(v) => {
            // A two-entry linear table between `v` and its float neighbour: no float
            // lies strictly between them, so lookups are exactly 0 or 1 on each side
            // (positions clamp outside the domain).
            let (lo, hi, table) = if blend == Blend::Mip {
                (unkey(key(v) - 1), v, vec![[0.0; 4], [0.0, 0.0, 0.0, 1.0]])
            } else {
                (v, unkey(key(v) + 1), vec![[0.0, 0.0, 0.0, 1.0], [0.0; 4]])
            };
            TransferFunction::from_table((lo, hi), table, Interpolation::Linear)
                .with_unit_distance(tf_unit(tf))
        }
    }
}

/// The explicit unit distance of `tf`, if any (relevance reads it; a step table makes
/// the answer independent of it, but keep the same meaning).
fn tf_unit(tf: &TransferFunction) -> Option<f32> {
    let probe = tf.unit_distance([f32::INFINITY; 3]);
    probe.is_finite().then_some(probe)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::pyramid::{Pyramid, PyramidOptions};
    use crate::core::relevance::Relevance;
    use crate::core::transfer::ControlPoint;
    use crate::core::volume::{Volume, VoxelData};
    use proptest::prelude::*;

    fn hat() -> TransferFunction {
        // Non-monotone: opacity rises to 0.6 at 120 and falls back to 0 at 200.
        let p = |value, rgba| ControlPoint { value, rgba };
        TransferFunction::from_points(
            &[
                p(0.0, [0.0, 0.0, 1.0, 0.0]),
                p(120.0, [0.0, 1.0, 0.0, 0.6]),
                p(200.0, [1.0, 0.0, 0.0, 0.0]),
                p(255.0, [1.0, 1.0, 1.0, 0.0]),
            ],
            256,
        )
        .unwrap()
    }

    #[test]
    fn visible_value_is_the_edge_of_the_threshold() {
        let tf = hat();
        let Visible::From(v) = visible_value(&tf, Blend::Mip, 0.3) else {
            panic!("expected a value")
        };
        // α = 0.6·v/120 reaches 0.3 at v = 60.
        assert!((v - 60.0).abs() < 1e-3, "{v}");
        assert!(tf.lookup(v)[3] >= 0.3);
        assert!(tf.lookup(unkey(key(v) - 1))[3] < 0.3);
        let Visible::From(w) = visible_value(&tf, Blend::Minip, 0.3) else {
            panic!("expected a value")
        };
        // Falling edge: 0.6·(200 − v)/80 = 0.3 at v = 160.
        assert!((w - 160.0).abs() < 1e-3, "{w}");
        assert!(tf.lookup(w)[3] >= 0.3);
        assert!(tf.lookup(unkey(key(w) + 1))[3] < 0.3);
        assert_eq!(visible_value(&tf, Blend::Mip, 0.7), Visible::Nothing);
    }

    #[test]
    fn step_table_is_exactly_zero_or_one() {
        let tf = hat();
        let step = relevance_colormap(&tf, Blend::Mip, 0.3);
        let Visible::From(v) = visible_value(&tf, Blend::Mip, 0.3) else {
            panic!()
        };
        assert_eq!(step.lookup(v)[3], 1.0);
        assert_eq!(step.lookup(unkey(key(v) - 1))[3], 0.0);
        assert_eq!(step.max_alpha(0.0, v), 1.0);
        assert_eq!(step.max_alpha(0.0, unkey(key(v) - 1)), 0.0);
        assert_eq!(step.max_alpha(250.0, 255.0), 1.0);
        let mirrored = relevance_colormap(&tf, Blend::Minip, 0.3);
        assert_eq!(mirrored.max_alpha(0.0, 255.0), 1.0);
        assert_eq!(mirrored.max_alpha(161.0, 255.0), 0.0);
    }

    fn volume(n: usize, seed: u64) -> Volume {
        let mut s = seed | 1;
        let data: Vec<u8> = (0..n * n * n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                // Mostly dark with bright specks, as sparse data is.
                let r = (s >> 24) as u8;
                if r > 200 { r } else { r / 4 }
            })
            .collect();
        Volume::new([n; 3], [1.0, 1.0, 2.0], VoxelData::U8(data)).unwrap()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// MIP relevance keeps every cell whose maximum reaches v_vis and drops every
        /// other one (minIP: minimum at most the largest visible value), at every level.
        #[test]
        fn projection_relevance_is_max_at_least_v_vis(
            seed in 1u64..1_000_000,
            peak in 10.0f32..250.0,
            height in 0.05f32..1.0,
            thres in 0.01f32..0.5,
        ) {
            let p = |value, rgba| ControlPoint { value, rgba };
            let tf = TransferFunction::from_points(
                &[
                    p(0.0, [0.0, 0.0, 1.0, 0.0]),
                    p(peak, [0.0, 1.0, 0.0, height]),
                    p(255.0, [1.0, 0.0, 0.0, 0.0]),
                ],
                256,
            )
            .unwrap();
            let v = volume(12, seed);
            let pyramid = Pyramid::build(
                &v,
                PyramidOptions { min_extent: 2, ..Default::default() },
                &|_, _| {},
            )
            .unwrap();
            for blend in [Blend::Mip, Blend::Minip] {
                let step = relevance_colormap(&tf, blend, thres);
                let rel = Relevance::new(&step, &pyramid, v.spacing(), thres);
                let vis = visible_value(&tf, blend, thres);
                for l in 0..pyramid.levels.len() {
                    let level = &pyramid.levels[l];
                    let region = crate::core::CellBox {
                        lo: [0; 3],
                        hi: level.dims,
                    };
                    let ranges = pyramid.cells(&v, l, &region);
                    let tags = rel.tags(&pyramid, &v, l, &region);
                    for (m, tag) in ranges.iter().zip(tags) {
                        let (fmin, fmax) = (pyramid.codec.value(m[0]), pyramid.codec.value(m[1]));
                        let want = match (vis, blend) {
                            (Visible::Nothing, _) => false,
                            (Visible::Everything, _) => true,
                            (Visible::From(t), Blend::Mip) => fmax >= t,
                            (Visible::From(t), _) => fmin <= t,
                        };
                        prop_assert_eq!(tag, want, "{:?} level {} range {:?} vis {:?}", blend, l, m, vis);
                    }
                }
            }
        }
    }
}
