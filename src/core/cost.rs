//! The frame-cost model that cost-driven bricking optimises (issue 10).
//!
//! A frame of the slicing renderer costs
//!
//! ```text
//! frame_ms = c_brick·bricks + c_poly·polygons + c_frag·fragments + c_edge·edges
//! ```
//!
//! - `bricks`: one draw call and one back-to-front visit each;
//! - `polygons`: slice polygons (vertex work and triangle setup);
//! - `fragments`: projected fragments, i.e. pixels shaded summed over slices;
//! - `edges`: pixels of slice-polygon outline summed over slices. A rasterizer shades
//!   whole pixel blocks, so the blocks an outline crosses cost beyond the fragments
//!   inside it (lavapipe: 4×4 blocks; on brain's bricks these are a fifth of the frame,
//!   and without this term no fit of the other three came within 7 % of five brain
//!   brickings, against 2 % with it).
//!
//! Fragments rather than covered voxels: what the GPU pays for is pixels, and the pixels a
//! covered cell produces depend on the image size, the slice count and how large the
//! volume appears (a 200³ molecule fills the same image as a 1000³ stack with 125× fewer
//! cells). For a camera framing the volume's bounding sphere (`diag` cells across the
//! image of `pixels`) with `slices` slices over the volume's depth along the view, a box
//! of `V` cells yields about `V · ρ · pixels / diag²` fragments, `ρ = slices / depth`
//! being the slices per cell; about `w · ρ` polygons, `w` being the box's mean width
//! `(sx + sy + sz) / 2` (Cauchy: the mean width of a box over all directions); and about
//! `(π/4) · S · ρ · √pixels / diag` outline pixels, `S` being its surface area (the
//! outlines of parallel sections integrate to `∫ sin θ dA` over the surface, whose mean
//! over directions is `π/4 · S`). The bricking serves every view, so it takes `ρ` as
//! `slices` times the mean of `1 / depth` over directions: a flat volume seen face on
//! is shallow and densely sliced, which the diagonal (the depth this model used before)
//! missed by 2× on brain. A prediction for one view takes that view's depth
//! ([`FrameShape::along`]).
//!
//! Coefficients are per device: `sparsevol calibrate` measures them and writes
//! [`CostModel::save`]'s file; [`CostModel::for_device`] reads it, else falls back to the
//! built-in defaults for lavapipe or for a typical discrete GPU.

use std::path::{Path, PathBuf};

use glam::Vec3;

use super::brick::CellBox;
use super::error::{Error, Result};
use super::slice::spacing_for_slices;

/// Per-device coefficients, milliseconds per unit.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CostModel {
    /// Device the coefficients were measured (or assumed) for.
    pub device: String,
    /// Milliseconds per brick (draw call, order, per-brick slicing setup).
    pub c_brick: f64,
    /// Milliseconds per slice polygon.
    pub c_poly: f64,
    /// Milliseconds per projected fragment.
    pub c_frag: f64,
    /// Milliseconds per pixel of slice-polygon outline (absent in files written before
    /// the term existed: 0).
    #[serde(default)]
    pub c_edge: f64,
    /// Where the numbers come from (`built-in` or `calibrated <date>`).
    #[serde(default)]
    pub source: String,
}

impl CostModel {
    /// Built-in defaults for Mesa lavapipe (llvmpipe, LLVM 15, 2 cores of an EPYC): the
    /// medians of ten `sparsevol calibrate` runs there (with its half-size frames),
    /// rounded. With them `bench`'s predicted frames were 0.97× the measured ones
    /// (median over its 24 rows; 19 within 10 % once scaled), against 1.46× with the
    /// previous defaults (1.5e-3, 1.5e-3, 2.2e-5, 3e-5), whose AMR frames were the same
    /// within noise relative to the full volume's. Brain's AMR frame is flat around the
    /// optimum (251–322 bricks from the ten calibrations, 338–417 ms for c_brick
    /// 5e-5–1.5e-3 and c_edge 5e-6), so a device 2× faster or slower bricks about as
    /// well with these.
    pub fn lavapipe() -> Self {
        CostModel {
            device: "llvmpipe".into(),
            c_brick: 3e-3,
            c_poly: 4e-4,
            c_frag: 1.45e-5,
            c_edge: 4.2e-5,
            source: "built-in".into(),
        }
    }

    /// Built-in defaults for a typical discrete GPU (not calibrated: no such device was
    /// at hand). Per brick ~2 µs (a draw, a descriptor rebind, its back-to-front visit);
    /// per polygon 0.1 µs, which is CPU work on every device (slicing on the CPU was
    /// measured at 0.1–0.5 µs a polygon here, and its ~7 vertices go through the vertex
    /// ring); per fragment 0.1 ns (~10 Gfragments/s: a 3D-texture fetch, a colormap
    /// fetch and blending into a float target). Relative to fragments a brick costs
    /// 20 000 fragments here against ~200 on lavapipe, so the bricking makes far fewer,
    /// larger bricks.
    pub fn discrete() -> Self {
        CostModel {
            device: "discrete".into(),
            c_brick: 2e-3,
            c_poly: 1e-4,
            c_frag: 1e-7,
            c_edge: 0.0,
            source: "built-in".into(),
        }
    }

    /// The built-in default for a device name: lavapipe for llvmpipe / lavapipe /
    /// software devices, the discrete-GPU default otherwise.
    pub fn builtin(device: &str) -> Self {
        let d = device.to_ascii_lowercase();
        if d.contains("llvmpipe") || d.contains("lavapipe") || d.contains("software") {
            CostModel::lavapipe()
        } else {
            CostModel::discrete()
        }
    }

    /// The calibrated model in the coefficients file when one exists for `device`, else
    /// [`CostModel::builtin`]. A file that cannot be read or parsed is ignored (the
    /// defaults are always usable); use [`CostModel::load`] to see its error.
    pub fn for_device(device: &str) -> Self {
        coefficients_path()
            .and_then(|p| CostModel::load(&p).ok())
            .and_then(|models| models.into_iter().find(|m| m.device == device))
            .unwrap_or_else(|| CostModel::builtin(device))
    }

    /// The models stored in a coefficients file (a JSON list).
    pub fn load(path: &Path) -> Result<Vec<CostModel>> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::invalid("cost coefficients", format!("{}: {e}", path.display())))?;
        let models: Vec<CostModel> = serde_json::from_str(&text)
            .map_err(|e| Error::invalid("cost coefficients", format!("{}: {e}", path.display())))?;
        for m in &models {
            m.check()?;
        }
        Ok(models)
    }

    /// Stores this model in the coefficients file at `path`, replacing the entry of the
    /// same device and keeping the others.
    pub fn save(&self, path: &Path) -> Result<()> {
        self.check()?;
        let mut models = CostModel::load(path).unwrap_or_default();
        models.retain(|m| m.device != self.device);
        models.push(self.clone());
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| {
                Error::invalid("cost coefficients", format!("{}: {e}", dir.display()))
            })?;
        }
        let text = serde_json::to_string_pretty(&models)
            .map_err(|e| Error::invalid("cost coefficients", e.to_string()))?;
        std::fs::write(path, text)
            .map_err(|e| Error::invalid("cost coefficients", format!("{}: {e}", path.display())))
    }

    fn check(&self) -> Result<()> {
        for (name, c) in [
            ("c_brick", self.c_brick),
            ("c_poly", self.c_poly),
            ("c_frag", self.c_frag),
            ("c_edge", self.c_edge),
        ] {
            if !c.is_finite() || c < 0.0 {
                return Err(Error::invalid(
                    "cost coefficients",
                    format!(
                        "{} of `{}` is {c}; must be finite and ≥ 0",
                        name, self.device
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Predicted milliseconds of a frame with these counts.
    pub fn predict(&self, bricks: u64, polygons: u64, fragments: f64, edges: f64) -> f64 {
        self.c_brick * bricks as f64
            + self.c_poly * polygons as f64
            + self.c_frag * fragments
            + self.c_edge * edges
    }

    /// The weights the bricking optimises for frames of `view`.
    pub fn weights(&self, view: &FrameShape) -> BoxCost {
        BoxCost {
            per_brick: self.c_brick,
            per_width: self.c_poly * view.polygons_per_width(),
            per_cell: self.c_frag * view.fragments(1),
            per_area: self.c_edge * view.edges_per_area(),
        }
    }
}

/// What a frame looks like, for the view-independent estimates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameShape {
    /// Slices over the volume's depth along the view (what `--slices` counts).
    pub slices: f64,
    /// Pixels of the image.
    pub pixels: f64,
    /// The volume's extent per axis in cells (spacing-weighted, in units of the
    /// smallest spacing).
    pub extent_cells: [f64; 3],
    /// World units per cell of those (the smallest spacing).
    pub cell_size: f64,
    /// `1 / depth` of the volume along the view, in those cells: its mean over all view
    /// directions ([`FrameShape::new`]) or its value for one ([`FrameShape::along`]).
    /// Slices are spread over the depth, so `slices · inv_depth` is the slices per cell.
    pub inv_depth: f64,
}

impl FrameShape {
    /// The shape of a frame of a volume with `cells` and `spacing`, `slices` slices and a
    /// `width × height` image, averaged over view directions.
    pub fn new(cells: [u32; 3], spacing: [f32; 3], slices: u32, width: u32, height: u32) -> Self {
        let smin = spacing
            .iter()
            .copied()
            .fold(f32::INFINITY, f32::min)
            .max(1e-12);
        let extent = [0, 1, 2].map(|a| cells[a] as f64 * (spacing[a] / smin) as f64);
        FrameShape {
            slices: slices as f64,
            pixels: width as f64 * height as f64,
            extent_cells: extent,
            cell_size: smin as f64,
            inv_depth: mean_inverse_depth(extent),
        }
    }

    /// This shape seen along `dir` (world space) with the slices spread over the depth
    /// of world `bounds` (as [`spacing_for_slices`] spreads them): for predicting one
    /// view's frame.
    pub fn along(mut self, bounds: ([f32; 3], [f32; 3]), dir: Vec3) -> Self {
        let depth = spacing_for_slices(bounds, dir.normalize_or_zero(), 1) as f64;
        if depth.is_finite() && depth > f32::MIN_POSITIVE as f64 {
            self.inv_depth = self.cell_size / depth;
        }
        self
    }

    /// The volume's diagonal in cells: what the image spans.
    pub fn diag_cells(&self) -> f64 {
        self.extent_cells.iter().map(|e| e * e).sum::<f64>().sqrt()
    }

    /// The depth over which `--slices` slices spread, in cells: the mean width, the
    /// depth averaged over view directions (for a box, half its edge lengths' sum).
    pub fn mean_width(&self) -> f64 {
        self.extent_cells.iter().sum::<f64>() * 0.5
    }

    /// Slices per cell of depth.
    fn density(&self) -> f64 {
        self.slices * self.inv_depth
    }

    /// Estimated fragments of `cells` covered cells: sections `1/density` apart, each
    /// cell face `pixels / diag²` pixels.
    pub fn fragments(&self, cells: u64) -> f64 {
        let d = self.diag_cells().max(1.0);
        cells as f64 * self.density() * self.pixels / (d * d)
    }

    /// Estimated slice polygons of a box per cell of its mean width.
    pub fn polygons_per_width(&self) -> f64 {
        self.density()
    }

    /// Estimated outline pixels of bricks whose surfaces add up to `area` cell faces.
    pub fn edges(&self, area: u64) -> f64 {
        area as f64 * self.edges_per_area()
    }

    fn edges_per_area(&self) -> f64 {
        let d = self.diag_cells().max(1.0);
        std::f64::consts::FRAC_PI_4 * self.density() * self.pixels.sqrt() / d
    }
}

/// Depth of a box of `extent` along the unit vector `n`.
fn depth_along(extent: [f64; 3], n: [f64; 3]) -> f64 {
    (0..3).map(|a| extent[a] * n[a].abs()).sum::<f64>().max(1.0)
}

/// The mean of `1 / depth` of a box of `extent` over view directions (2048 points of a
/// Fibonacci hemisphere: depth is the same both ways). A flat box seen face on is shallow,
/// and its slices are dense: the mean of the inverse, not the inverse of the mean width.
fn mean_inverse_depth(extent: [f64; 3]) -> f64 {
    const N: usize = 2048;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..N)
        .map(|i| {
            let z = 1.0 - (i as f64 + 0.5) / N as f64; // (0, 1): one hemisphere
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            1.0 / depth_along(extent, [r * phi.cos(), r * phi.sin(), z])
        })
        .sum::<f64>()
        / N as f64
}

/// The cost of one box as a brick, in milliseconds:
/// `per_brick + per_width · mean width + per_cell · cells + per_area · surface area`.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct BoxCost {
    pub per_brick: f64,
    /// Per cell of mean width (polygons: slices crossing the box).
    pub per_width: f64,
    /// Per covered cell (fragments).
    pub per_cell: f64,
    /// Per cell face of the box's surface (outline pixels).
    pub per_area: f64,
}

impl BoxCost {
    /// Cost of a box of `size` finest cells.
    #[inline]
    pub fn of_size(&self, size: [u64; 3]) -> f64 {
        let w = (size[0] + size[1] + size[2]) as f64 * 0.5;
        self.per_brick
            + self.per_width * w
            + self.per_cell * (size[0] * size[1] * size[2]) as f64
            + self.per_area * area_of(size) as f64
    }

    /// Cost of a box of finest cells.
    #[inline]
    pub fn of(&self, b: &CellBox) -> f64 {
        self.of_size(b.size().map(|n| n as u64))
    }

    /// Cost of a set of bricks.
    pub fn total<'a>(&self, boxes: impl IntoIterator<Item = &'a CellBox>) -> f64 {
        boxes.into_iter().map(|b| self.of(b)).sum()
    }
}

/// Surface area of a box of `size` cells, in cell faces.
fn area_of(size: [u64; 3]) -> u64 {
    2 * (size[0] * size[1] + size[1] * size[2] + size[2] * size[0])
}

/// Summed surface area of `boxes`, in cell faces ([`FrameShape::edges`]).
pub fn surface<'a>(boxes: impl IntoIterator<Item = &'a CellBox>) -> u64 {
    boxes
        .into_iter()
        .map(|b| area_of(b.size().map(|n| n as u64)))
        .sum()
}

/// Where the coefficients file lives: `$SPARSEVOL_COST` if set, else
/// `$XDG_CONFIG_HOME/sparsevol/cost.json`, else `~/.config/sparsevol/cost.json`.
pub fn coefficients_path() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("SPARSEVOL_COST") {
        return Some(PathBuf::from(p));
    }
    let base = match std::env::var_os("XDG_CONFIG_HOME") {
        Some(x) if !x.is_empty() => PathBuf::from(x),
        _ => PathBuf::from(std::env::var_os("HOME")?).join(".config"),
    };
    Some(base.join("sparsevol").join("cost.json"))
}

/// Least-squares fit of the coefficients `(c_brick, c_poly, c_frag, c_edge)` ≥ 0 to
/// measured frames `([bricks, polygons, fragments, edges], ms)`, in relative error:
/// timing noise grows with the frame, and fitted in milliseconds the few long frames
/// (fragments) decided the per-brick and per-polygon terms, which only the short frames
/// measure (on lavapipe, c_brick came out anywhere in 1–5.4 µs from run to run).
/// Coefficients that come out negative are fixed at zero and the rest refitted (a tiny
/// non-negative least squares: every subset of free coefficients, the best
/// non-negative solution kept).
pub fn fit(samples: &[([f64; 4], f64)]) -> Option<[f64; 4]> {
    // Each frame divided by its own time: the fit then minimises Σ (predicted/ms − 1)².
    let samples: Vec<([f64; 4], f64)> = samples
        .iter()
        .filter(|(_, ms)| *ms > 0.0)
        .map(|(x, ms)| (x.map(|v| v / ms), 1.0))
        .collect();
    let samples = &samples[..];
    let mut best: Option<([f64; 4], f64)> = None;
    for mask in 1u8..16 {
        let free: Vec<usize> = (0..4).filter(|&i| mask >> i & 1 == 1).collect();
        let n = free.len();
        // Normal equations, scaled per column for conditioning.
        let scale: Vec<f64> = free
            .iter()
            .map(|&i| {
                samples
                    .iter()
                    .map(|s| s.0[i].abs())
                    .fold(0.0, f64::max)
                    .max(1e-30)
            })
            .collect();
        let mut a = vec![vec![0.0; n + 1]; n];
        for (x, ms) in samples {
            for r in 0..n {
                let xr = x[free[r]] / scale[r];
                for c in 0..n {
                    a[r][c] += xr * x[free[c]] / scale[c];
                }
                a[r][n] += xr * ms;
            }
        }
        let Some(x) = solve(a) else { continue };
        if x.iter().any(|&v| v < 0.0 || !v.is_finite()) {
            continue;
        }
        let mut coef = [0.0; 4];
        for (k, &i) in free.iter().enumerate() {
            coef[i] = x[k] / scale[k];
        }
        let err: f64 = samples
            .iter()
            .map(|(x, ms)| ((0..4).map(|i| coef[i] * x[i]).sum::<f64>() - ms).powi(2))
            .sum();
        if best.as_ref().is_none_or(|(_, e)| err < *e) {
            best = Some((coef, err));
        }
    }
    best.map(|(c, _)| c)
}

/// Gaussian elimination with partial pivoting on an augmented `n × (n+1)` matrix.
fn solve(mut a: Vec<Vec<f64>>) -> Option<Vec<f64>> {
    let n = a.len();
    for c in 0..n {
        let p = (c..n).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c].abs() < 1e-12 {
            return None;
        }
        a.swap(c, p);
        let pivot = a[c].clone();
        for (r, row) in a.iter_mut().enumerate() {
            if r != c {
                let f = row[c] / pivot[c];
                for (x, p) in row[c..].iter_mut().zip(&pivot[c..]) {
                    *x -= f * p;
                }
            }
        }
    }
    Some((0..n).map(|i| a[i][n] / a[i][i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_noisy_long_frame_does_not_decide_the_small_terms() {
        // Frames shaped as `calibrate`'s full-size ones on lavapipe (7–550 ms), the
        // longest 6 % slow.
        let truth = [4e-3, 1e-3, 1.4e-5, 3e-5];
        let x: [[f64; 4]; 14] = [
            [512.0, 1595.0, 194104.0, 65133.0],
            [512.0, 4799.0, 582312.0, 195400.0],
            [2048.0, 6394.0, 776416.0, 260533.0],
            [2048.0, 19197.0, 2329248.0, 781599.0],
            [8192.0, 25605.0, 3105664.0, 1042132.0],
            [8192.0, 76805.0, 9316992.0, 3126397.0],
            [128.0, 797.0, 388208.0, 65133.0],
            [128.0, 2399.0, 1164624.0, 195400.0],
            [512.0, 3198.0, 1552832.0, 260533.0],
            [512.0, 9600.0, 4658496.0, 781599.0],
            [128.0, 1598.0, 3105664.0, 260533.0],
            [128.0, 4799.0, 9316992.0, 781599.0],
            [64.0, 1599.0, 12422655.0, 521066.0],
            [64.0, 4799.0, 37267966.0, 1563199.0],
        ];
        let ms = |x: &[f64; 4]| (0..4).map(|i| truth[i] * x[i]).sum::<f64>();
        let mut samples: Vec<_> = x.iter().map(|x| (*x, ms(x))).collect();
        samples[13].1 *= 1.06;
        let c = fit(&samples).unwrap();
        // Fitted in milliseconds, the one slow frame moved c_poly by 61 % and c_edge by
        // 65 %, and the other frames' predictions by up to 5.3 %.
        for (i, name) in [(1, "c_poly"), (3, "c_edge")] {
            assert!((c[i] / truth[i] - 1.0).abs() < 0.25, "{name}: {c:?}");
        }
        for x in &x[..13] {
            let p: f64 = (0..4).map(|i| c[i] * x[i]).sum();
            assert!((p / ms(x) - 1.0).abs() < 0.03, "{x:?}: {p} for {}", ms(x));
        }
    }

    #[test]
    fn fit_recovers_known_coefficients() {
        let truth = [0.01, 0.002, 3e-5, 4e-4];
        let samples: Vec<([f64; 4], f64)> = [
            [10.0, 500.0, 1e5, 2e4],
            [900.0, 20000.0, 3e5, 9e5],
            [50.0, 4000.0, 5e6, 3e5],
            [3000.0, 90000.0, 2e6, 4e6],
            [1.0, 1200.0, 5e7, 1e5],
            [200.0, 8000.0, 1e6, 1e6],
        ]
        .iter()
        .map(|x| (*x, (0..4).map(|i| truth[i] * x[i]).sum()))
        .collect();
        let c = fit(&samples).unwrap();
        for i in 0..4 {
            assert!(
                (c[i] - truth[i]).abs() <= 1e-6 * truth[i].max(1e-9) + 1e-12,
                "{c:?}"
            );
        }
        // A model that cannot be negative: a decreasing cost in bricks is fitted as 0.
        let s2: Vec<_> = samples
            .iter()
            .map(|(x, _)| (*x, 1.0 + x[2] * 1e-5 - x[0] * 1e-6))
            .collect();
        let c = fit(&s2).unwrap();
        assert!(c.iter().all(|&v| v >= 0.0), "{c:?}");
        // Frames that never vary a term (no outlines measured) leave it at 0.
        let s3: Vec<_> = samples
            .iter()
            .map(|(x, _)| {
                let x = [x[0], x[1], x[2], 0.0];
                (x, (0..3).map(|i| truth[i] * x[i]).sum())
            })
            .collect();
        let c = fit(&s3).unwrap();
        assert_eq!(c[3], 0.0);
        assert!((c[2] - truth[2]).abs() <= 1e-6 * truth[2], "{c:?}");
    }

    #[test]
    fn outline_estimate_scales_surface_by_slice_density_and_pixels() {
        // A unit-spaced 100³ cube, 150 slices, one pixel per cell of diagonal across:
        // outlines sum to (π/4)·S·ρ pixels of √pixels/diag each, ρ the slices per cell
        // (the π/4 is checked against real sections in `tests/core_slice.rs`).
        let f = FrameShape::new([100, 100, 100], [1.0; 3], 150, 173, 173);
        let cube = CellBox::new([0; 3], [100; 3]);
        let s = surface([&cube]);
        assert_eq!(s, 60_000);
        let rho = 150.0 * f.inv_depth;
        let want = std::f64::consts::FRAC_PI_4 * 6e4 * rho * (173.0 / f.diag_cells());
        assert!((f.edges(s) - want).abs() < 1e-6 * want);
        // The bricking weighs a box's surface with the same factor.
        let mut m = CostModel::lavapipe();
        (m.c_brick, m.c_poly, m.c_frag, m.c_edge) = (0.0, 0.0, 0.0, 2e-3);
        let w = m.weights(&f);
        assert!((w.of(&cube) - 2e-3 * want).abs() < 1e-9 * want);
    }

    /// Random unit vectors (an LCG and rejection), independent of the quadrature.
    fn random_directions(n: usize) -> Vec<[f64; 3]> {
        let mut rng = crate::core::test_rng::Lcg::new(0x2545_f491_4f6c_dd1d);
        let mut u = move || (rng.next() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
        let mut out = Vec::new();
        while out.len() < n {
            let v = [u(), u(), u()];
            let l = v.iter().map(|c| c * c).sum::<f64>().sqrt();
            if l > 1e-3 && l <= 1.0 {
                out.push(v.map(|c| c / l));
            }
        }
        out
    }

    #[test]
    fn slice_density_is_the_mean_inverse_depth_over_directions() {
        let dirs = random_directions(200_000);
        for (cells, spacing) in [
            ([100, 100, 100], [1.0; 3]),
            ([748, 494, 99], [1.0, 1.0, 1.0]),
            ([399, 19, 19], [1.0; 3]),
            ([100, 100, 50], [1.0, 1.0, 2.0]),
        ] {
            let f = FrameShape::new(cells, spacing, 300, 100, 100);
            let e = f.extent_cells;
            let mc = dirs.iter().map(|n| 1.0 / depth_along(e, *n)).sum::<f64>() / dirs.len() as f64;
            assert!(
                (f.inv_depth - mc).abs() <= 0.005 * mc,
                "{cells:?}: quadrature {} against Monte Carlo {mc}",
                f.inv_depth
            );
            // A flat box is sliced far denser than its mean width says (Jensen).
            assert!(f.inv_depth * f.mean_width() >= 1.0 - 1e-9);
        }
        let slab = FrameShape::new([748, 494, 99], [1.0; 3], 1, 1, 1);
        assert!(
            slab.inv_depth * slab.mean_width() > 1.1,
            "{}",
            slab.inv_depth * slab.mean_width()
        );
        // Seen along one axis, the depth is that extent (bounds in world units).
        let s = FrameShape::new([100, 50, 25], [2.0, 2.0, 4.0], 200, 10, 10);
        assert_eq!(s.extent_cells, [100.0, 50.0, 50.0]);
        let seen = s.along(([0.0; 3], [200.0, 100.0, 100.0]), Vec3::new(0.0, 0.0, -3.0));
        assert!(
            (seen.inv_depth - 1.0 / 50.0).abs() < 1e-9,
            "{}",
            seen.inv_depth
        );
        assert!((seen.fragments(1) - 200.0 / 50.0 * 100.0 / s.diag_cells().powi(2)).abs() < 1e-9);
    }

    #[test]
    fn save_and_load_keep_other_devices() {
        let dir = std::env::temp_dir().join(format!("sv-cost-{}", std::process::id()));
        let path = dir.join("cost.json");
        let mut a = CostModel::lavapipe();
        a.device = "dev-a".into();
        let mut b = CostModel::discrete();
        b.device = "dev-b".into();
        a.save(&path).unwrap();
        b.save(&path).unwrap();
        a.c_brick = 0.5;
        a.save(&path).unwrap();
        let models = CostModel::load(&path).unwrap();
        assert_eq!(models.len(), 2);
        assert!(models.contains(&a) && models.contains(&b));
        std::fs::write(
            &path,
            "[{\"device\":\"x\",\"c_brick\":-1,\"c_poly\":0,\"c_frag\":0}]",
        )
        .unwrap();
        assert!(CostModel::load(&path).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn fragments_scale_with_cells_slices_and_pixels() {
        let f = FrameShape::new([100, 100, 100], [1.0; 3], 173, 100, 100);
        let full = f.fragments(1_000_000);
        let mut twice = f;
        twice.slices *= 2.0;
        twice.pixels *= 3.0;
        assert!((twice.fragments(1_000_000) - 6.0 * full).abs() < 1e-6 * full);
        assert!((f.fragments(500_000) * 2.0 - full).abs() < 1e-6 * full);
    }
}
