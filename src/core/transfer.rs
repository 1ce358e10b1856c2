//! `TransferFunction`: the colormap from scalar values to RGBA, its opacity correction,
//! and the O(1) range-max of opacity that drives relevance.
//!
//! Opacities are defined for a reference sample distance `d0` (by default one voxel
//! spacing, the smallest of the three; the same meaning as VTK's scalar opacity unit
//! distance). For another distance `d`, `α' = 1 − (1 − α)^(d/d0)`.

use super::error::{Error, Result};

/// Default number of table entries for non-u8 data.
pub const DEFAULT_ENTRIES: usize = 1024;
/// Largest table we build.
pub const MAX_ENTRIES: usize = 4096;

/// How values between table entries are looked up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interpolation {
    /// Piecewise linear between entries (scalar data).
    Linear,
    /// The nearest entry (label volumes).
    Nearest,
}

/// One control point: a value in data units and straight (not premultiplied) RGBA in 0..1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlPoint {
    pub value: f32,
    pub rgba: [f32; 4],
}

/// A colormap table over the data range `[domain.0, domain.1]`.
#[derive(Clone, Debug)]
pub struct TransferFunction {
    domain: (f32, f32),
    table: Vec<[f32; 4]>,
    interpolation: Interpolation,
    unit_distance: Option<f32>,
    alpha_max: SparseMax,
}

/// Opacity correction for a sample distance `ratio = d / d0`.
#[inline]
pub fn correct_alpha(alpha: f32, ratio: f32) -> f32 {
    1.0 - (1.0 - alpha.clamp(0.0, 1.0)).powf(ratio)
}

impl TransferFunction {
    /// A table of `entries` RGBA values sampled from piecewise-linear control points
    /// (sorted by value; clamped outside the first and last point), spanning the
    /// points' value range.
    pub fn from_points(points: &[ControlPoint], entries: usize) -> Result<Self> {
        if points.is_empty() {
            return Err(Error::invalid("colormap", "no control points"));
        }
        if !(2..=MAX_ENTRIES).contains(&entries) {
            return Err(Error::invalid(
                "colormap entries",
                format!("{entries}; expected 2..={MAX_ENTRIES}"),
            ));
        }
        let mut pts = points.to_vec();
        for p in &pts {
            if !p.value.is_finite() || p.rgba.iter().any(|c| !c.is_finite()) {
                return Err(Error::invalid("colormap", "control point is not finite"));
            }
        }
        pts.sort_by(|a, b| a.value.total_cmp(&b.value));
        let (lo, hi) = domain_of(pts[0].value, pts[pts.len() - 1].value)?;
        // In f64: the entries lie between lo and hi, so each one is a finite f32.
        let (lo64, span) = (lo as f64, hi as f64 - lo as f64);
        let table = (0..entries)
            .map(|i| {
                let v = (lo64 + span * i as f64 / (entries - 1) as f64) as f32;
                eval_points(&pts, v.clamp(lo, hi))
            })
            .collect();
        Ok(Self::from_table((lo, hi), table, Interpolation::Linear))
    }

    /// A transfer function from a ready table over `domain`.
    pub fn from_table(
        domain: (f32, f32),
        table: Vec<[f32; 4]>,
        interpolation: Interpolation,
    ) -> Self {
        let table: Vec<[f32; 4]> = table
            .into_iter()
            .map(|c| c.map(|x| x.clamp(0.0, 1.0)))
            .collect();
        let alpha: Vec<f32> = table.iter().map(|c| c[3]).collect();
        TransferFunction {
            domain,
            alpha_max: SparseMax::new(&alpha),
            table,
            interpolation,
            unit_distance: None,
        }
    }

    /// Parses control points from CSV text: `value,r,g,b,a` per line, `#` starts a
    /// comment, blank lines ignored. `source` names the file in errors.
    pub fn parse_csv(text: &str, source: &str) -> Result<Vec<ControlPoint>> {
        let mut points = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let bad = |msg: String| Error::format(source, format!("line {}", n + 1), msg);
            if fields.len() != 5 {
                return Err(bad(format!(
                    "expected 5 fields value,r,g,b,a, found {}",
                    fields.len()
                )));
            }
            let mut nums = [0f32; 5];
            for (x, f) in nums.iter_mut().zip(&fields) {
                *x = f
                    .parse::<f32>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| bad(format!("`{f}` is not a finite number")))?;
            }
            if nums[1..].iter().any(|c| !(0.0..=1.0).contains(c)) {
                return Err(bad("r, g, b, a must lie in 0..1".into()));
            }
            points.push(ControlPoint {
                value: nums[0],
                rgba: [nums[1], nums[2], nums[3], nums[4]],
            });
        }
        if points.is_empty() {
            return Err(Error::format(
                source,
                "control points",
                "the colormap has no points",
            ));
        }
        Ok(points)
    }

    /// Sets the reference distance `d0` in world units (None: the smallest voxel spacing).
    pub fn with_unit_distance(mut self, d0: Option<f32>) -> Self {
        self.unit_distance = d0;
        self
    }

    /// Switches to nearest-entry lookup (label volumes).
    pub fn with_interpolation(mut self, interpolation: Interpolation) -> Self {
        self.interpolation = interpolation;
        self
    }

    /// The reference distance `d0` for a volume with this spacing.
    pub fn unit_distance(&self, spacing: [f32; 3]) -> f32 {
        self.unit_distance
            .unwrap_or_else(|| spacing.iter().copied().fold(f32::INFINITY, f32::min))
    }

    /// The value range the table spans.
    pub fn domain(&self) -> (f32, f32) {
        self.domain
    }

    /// The table of straight RGBA entries (alpha per reference distance).
    pub fn table(&self) -> &[[f32; 4]] {
        &self.table
    }

    /// Lookup interpolation.
    pub fn interpolation(&self) -> Interpolation {
        self.interpolation
    }

    /// Fractional table position of a data value, clamped to the table.
    #[inline]
    pub fn position(&self, v: f32) -> f32 {
        let (lo, hi) = self.domain;
        // f64: `hi − lo` of two finite f32 never overflows here.
        let t = (v as f64 - lo as f64) / (hi as f64 - lo as f64);
        let last = (self.table.len() - 1) as f64;
        let x = (t * last).clamp(0.0, last);
        if x.is_nan() { 0.0 } else { x as f32 }
    }

    /// Straight RGBA at data value `v` (alpha per reference distance).
    #[inline]
    pub fn lookup(&self, v: f32) -> [f32; 4] {
        let x = self.position(v);
        match self.interpolation {
            Interpolation::Nearest => self.table[x.round() as usize],
            Interpolation::Linear => {
                let i = (x as usize).min(self.table.len() - 2);
                let f = x - i as f32;
                let (a, b) = (self.table[i], self.table[i + 1]);
                [0, 1, 2, 3].map(|c| a[c] + f * (b[c] - a[c]))
            }
        }
    }

    /// Opacity at table position `x` (fractional).
    #[inline]
    fn alpha_at(&self, x: f32) -> f32 {
        match self.interpolation {
            Interpolation::Nearest => self.table[x.round() as usize][3],
            Interpolation::Linear => {
                let i = (x as usize).min(self.table.len() - 2);
                let f = x - i as f32;
                let (a, b) = (self.table[i][3], self.table[i + 1][3]);
                a + f * (b - a)
            }
        }
    }

    /// The largest opacity the colormap takes on the value range `[vmin, vmax]`, in O(1):
    /// the interpolated ends and a sparse-table max over the entries strictly between.
    pub fn max_alpha(&self, vmin: f32, vmax: f32) -> f32 {
        self.max_alpha_between(self.position(vmin), self.position(vmax.max(vmin)))
    }

    /// [`TransferFunction::max_alpha`] between table positions `a <= b`
    /// ([`TransferFunction::position`]), for callers that reuse positions.
    pub fn max_alpha_between(&self, a: f32, b: f32) -> f32 {
        self.max_alpha_between_ends(a, b, [self.alpha_at(a), self.alpha_at(b)])
    }

    /// The opacity the colormap takes at table position `x` (interpolated, or the
    /// nearest entry's): what [`TransferFunction::max_alpha_between_ends`] takes.
    pub fn alpha_at_position(&self, x: f32) -> f32 {
        self.alpha_at(x)
    }

    /// [`TransferFunction::max_alpha_between`] given the opacities at `a` and `b`
    /// ([`TransferFunction::alpha_at_position`]): callers testing many adjacent
    /// intervals evaluate each end once (the 65 536 codes of u16 data, every colormap
    /// change).
    #[inline]
    pub fn max_alpha_between_ends(&self, a: f32, b: f32, [alpha_a, alpha_b]: [f32; 2]) -> f32 {
        match self.interpolation {
            Interpolation::Nearest => self.alpha_max.max(a.round() as usize, b.round() as usize),
            Interpolation::Linear => {
                let ends = alpha_a.max(alpha_b);
                // Positions lie in [0, last]: truncation is the floor, and the ceiling
                // one more unless integral. (`ceil`/`floor` are libm calls on the x86-64
                // baseline, half of a u16 colormap's relevance table.)
                let (fa, j) = (a as usize, b as usize);
                let i = fa + ((fa as f32) < a) as usize;
                if i <= j {
                    ends.max(self.alpha_max.max(i, j))
                } else {
                    ends
                }
            }
        }
    }

    /// The colormap that every relevance test reads: the threshold on the *table* opacity
    /// `Ã` equivalent to `A = 1 − (1 − Ã)^(d/d0) > alpha_thres` for cell diagonal `d`.
    pub fn table_alpha_threshold(&self, alpha_thres: f32, d: f32, d0: f32) -> f32 {
        // A > t  <=>  (1 − Ã)^(d/d0) < 1 − t  <=>  Ã > 1 − (1 − t)^(d0/d)
        1.0 - (1.0 - alpha_thres.clamp(0.0, 1.0)).powf(d0 / d)
    }

    /// True when no entry has any opacity.
    pub fn is_transparent(&self) -> bool {
        self.alpha_max.max(0, self.table.len() - 1) <= 0.0
    }
}

/// The table's domain for control points spanning `lo..=hi`: refused when the span
/// overflows f32 (the GPU computes `(v − lo)/(hi − lo)` in f32); a single value gets
/// the smallest representable width above it (at least 1).
pub fn domain_of(lo: f32, hi: f32) -> Result<(f32, f32)> {
    if !(lo.is_finite() && hi.is_finite() && (hi - lo).is_finite()) {
        return Err(Error::invalid(
            "colormap",
            format!(
                "control point values span {lo:e}..={hi:e}, wider than f32 can represent \
                 (hi − lo overflows); use values within ±1.7e38 of each other"
            ),
        ));
    }
    if hi > lo {
        return Ok((lo, hi));
    }
    // At |lo| ≥ 2^24, lo + 1 == lo in f32: step to the next representable value.
    let up = (lo + 1.0).max(lo.next_up());
    if up.is_finite() {
        Ok((lo, up))
    } else {
        Ok((lo.next_down(), lo))
    }
}

fn eval_points(pts: &[ControlPoint], v: f32) -> [f32; 4] {
    if v <= pts[0].value {
        return pts[0].rgba;
    }
    let last = pts[pts.len() - 1];
    if v >= last.value {
        return last.rgba;
    }
    // Between the first and last point here, so 1 ≤ i < len (clamped all the same).
    let i = pts
        .partition_point(|p| p.value <= v)
        .clamp(1, pts.len() - 1);
    let (a, b) = (pts[i - 1], pts[i]);
    let span = b.value - a.value;
    let f = if span > 0.0 {
        (v - a.value) / span
    } else {
        1.0
    };
    [0, 1, 2, 3].map(|c| a.rgba[c] + f * (b.rgba[c] - a.rgba[c]))
}

/// Sparse table for O(1) range-max queries over a fixed array.
#[derive(Clone, Debug)]
struct SparseMax {
    levels: Vec<Vec<f32>>,
}

impl SparseMax {
    fn new(values: &[f32]) -> Self {
        let mut levels = vec![values.to_vec()];
        let mut w = 1;
        while 2 * w <= values.len() {
            let prev = &levels[levels.len() - 1];
            let next = (0..=values.len() - 2 * w)
                .map(|i| prev[i].max(prev[i + w]))
                .collect();
            levels.push(next);
            w *= 2;
        }
        SparseMax { levels }
    }

    /// Max over `values[i..=j]`, `i <= j`.
    #[inline]
    fn max(&self, i: usize, j: usize) -> f32 {
        let len = j - i + 1;
        let k = usize::BITS - 1 - len.leading_zeros();
        let l = &self.levels[k as usize];
        l[i].max(l[j + 1 - (1 << k)])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_parses_and_names_bad_lines() {
        let pts = TransferFunction::parse_csv("# c\n0,0,0,0,0\n\n255, 1,1,1, 0.5 # x\n", "t.csv")
            .unwrap();
        assert_eq!(pts.len(), 2);
        assert_eq!(pts[1].rgba[3], 0.5);
        let e = TransferFunction::parse_csv("0,0,0,0\n", "t.csv").unwrap_err();
        assert!(e.to_string().contains("t.csv: line 1"), "{e}");
        let e = TransferFunction::parse_csv("0,0,0,0,2\n", "t.csv").unwrap_err();
        assert!(e.to_string().contains("0..1"), "{e}");
        assert!(TransferFunction::parse_csv("# nothing\n", "t.csv").is_err());
    }

    /// The O(1) interval max equals the brute-force one: the interpolated ends and every
    /// entry between (linear), or every entry nearest a position between (nearest), with
    /// ends on entries, between them and at the table's ends.
    #[test]
    fn interval_max_equals_brute_force() {
        let mut rng = crate::core::test_rng::Lcg::new(11);
        let mut rnd = move || rng.unit();
        for interp in [Interpolation::Linear, Interpolation::Nearest] {
            let table: Vec<[f32; 4]> = (0..37).map(|_| [0.0, 0.0, 0.0, rnd()]).collect();
            let last = (table.len() - 1) as f32;
            let tf = TransferFunction::from_table((0.0, 1.0), table.clone(), interp);
            let pos = |r: f32, p: f32| match (p * 4.0) as u32 {
                0 => (r * last).floor(),
                1 => last,
                _ => r * last,
            };
            for _ in 0..4000 {
                let (x, y) = (pos(rnd(), rnd()), pos(rnd(), rnd()));
                let (a, b) = (x.min(y), x.max(y));
                let want = match interp {
                    Interpolation::Linear => (0..table.len())
                        .filter(|&k| a <= k as f32 && k as f32 <= b)
                        .map(|k| table[k][3])
                        .fold(
                            tf.alpha_at_position(a).max(tf.alpha_at_position(b)),
                            f32::max,
                        ),
                    Interpolation::Nearest => (a.round() as usize..=b.round() as usize)
                        .map(|k| table[k][3])
                        .fold(0.0, f32::max),
                };
                assert_eq!(tf.max_alpha_between(a, b), want, "{interp:?} [{a}, {b}]");
            }
        }
    }

    #[test]
    fn piecewise_linear_and_clamped() {
        let pts = [
            ControlPoint {
                value: 10.0,
                rgba: [0.0, 0.0, 0.0, 0.0],
            },
            ControlPoint {
                value: 20.0,
                rgba: [1.0, 0.5, 0.0, 1.0],
            },
        ];
        let tf = TransferFunction::from_points(&pts, 11).unwrap();
        assert_eq!(tf.lookup(0.0), [0.0; 4]);
        assert_eq!(tf.lookup(30.0), [1.0, 0.5, 0.0, 1.0]);
        let m = tf.lookup(15.0);
        assert!((m[3] - 0.5).abs() < 1e-6 && (m[1] - 0.25).abs() < 1e-6);
    }

    #[test]
    fn extreme_spans_are_refused_or_exact_never_a_panic() {
        let pt = |value| ControlPoint {
            value,
            rgba: [value.signum().max(0.0), 0.0, 0.0, 1.0],
        };
        let e = TransferFunction::from_points(&[pt(-2e38), pt(2e38)], 16).unwrap_err();
        assert!(e.to_string().contains("overflows"), "{e}");
        // The widest span that fits f32 works, with finite entries at both ends.
        let tf = TransferFunction::from_points(&[pt(-1.7e38), pt(1.7e38)], 16).unwrap();
        assert_eq!(tf.lookup(-3e38)[0], 0.0);
        assert_eq!(tf.lookup(3e38)[0], 1.0);
        assert!(tf.lookup(f32::NAN).iter().all(|c| c.is_finite()));
        // A single point at 2^24 and at f32::MAX still gives a non-empty domain.
        for v in [16_777_216.0f32, f32::MAX, -f32::MAX] {
            let tf = TransferFunction::from_points(&[pt(v)], 8).unwrap();
            let (lo, hi) = tf.domain();
            assert!(
                hi > lo && lo.is_finite() && hi.is_finite(),
                "{v}: {lo}..{hi}"
            );
            assert!(tf.position(v).is_finite());
        }
    }

    #[test]
    fn correction_is_identity_at_reference_distance() {
        assert!((correct_alpha(0.3, 1.0) - 0.3).abs() < 1e-6);
        assert!((correct_alpha(0.5, 2.0) - 0.75).abs() < 1e-6);
        let tf = TransferFunction::from_points(
            &[ControlPoint {
                value: 0.0,
                rgba: [0.0; 4],
            }],
            4,
        )
        .unwrap();
        let t = tf.table_alpha_threshold(0.03, 2.0, 1.0);
        assert!((correct_alpha(t, 2.0) - 0.03).abs() < 1e-6);
    }
}
