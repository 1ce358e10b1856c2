//! Tests of the ray caster: the 1D integrators against closed forms, node reuse,
//! transparency weighting, and images of a small analytic `peak` volume.

use std::cell::RefCell;

use super::integrate::{self, AdaptiveParams, Sample, StandardParams, Workspace};
use super::render::{Mode, RenderOptions, Scene, reference_image};
use super::skip::{Occupancy, relevant_blocks};
use crate::core::blend::Blend;
use crate::core::camera::{Camera, Orbit};
use crate::core::metrics::psnr;
use crate::core::transfer::{ControlPoint, TransferFunction};
use crate::core::volume::{Volume, VoxelData};

const NO_TERMINATION: StandardParams = StandardParams {
    step: 0.0,
    min_transparency: 0.0,
};

fn std_params(step: f64) -> StandardParams {
    StandardParams {
        step,
        ..NO_TERMINATION
    }
}

fn adaptive_params(initial_step: f64, ctol: f64) -> AdaptiveParams {
    AdaptiveParams {
        initial_step,
        ctol,
        min_transparency: 0.0,
        max_depth: 20,
        max_intervals: 1 << 16,
    }
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// Constant emission and absorption: `I = q/κ·(1 − e^{−κL})`, `T = e^{−κL}`.
#[test]
fn constant_medium_matches_closed_form() {
    let (q, kappa, len) = ([0.6, 0.3, 0.1], 2.0, 1.5);
    let f = |_s: f64| Sample::new(q, kappa);
    let exact = |c: usize| q[c] / kappa * (1.0 - (-kappa * len).exp());
    let r = integrate::standard(&[(0.0, len)], &std_params(0.01), f);
    for c in 0..3 {
        assert!(rel(r.color[c], exact(c)) < 1e-4, "{:?}", r.color);
    }
    assert!(rel(r.transparency, (-kappa * len).exp()) < 1e-12);
    let mut ws = Workspace::new();
    let ctol = 1e-3;
    let a = integrate::adaptive(&mut ws, &[(0.0, len)], &adaptive_params(0.5, ctol), f);
    for c in 0..3 {
        assert!(rel(a.color[c], exact(c)) < ctol, "{:?}", a.color);
    }
    // A homogeneous layer reproduces the GPU's opacity correction: colour c·α'.
    let (rgb, alpha, d0, delta) = (0.8, 0.3f64, 0.5, 0.2);
    let k = -(1.0 - alpha).ln() / d0;
    let r = integrate::standard(&[(0.0, delta)], &std_params(delta / 64.0), |_s: f64| {
        Sample::new([rgb * k; 3], k)
    });
    let corrected = 1.0 - (1.0 - alpha).powf(delta / d0);
    assert!(rel(r.color[0], rgb * corrected) < 1e-4);
    assert!(rel(1.0 - r.transparency, corrected) < 1e-9);
}

/// Linear emission in a constant medium, and a linear absorption ramp with emission
/// proportional to it (colormap-like), both with closed forms.
/// An integrand, its length, and the exact intensity and transparency.
type Case = (Box<dyn Fn(f64) -> Sample>, f64, [f64; 2]);

fn ramps() -> Vec<Case> {
    let len: f64 = 2.0;
    // q = a + b s, κ const: I = a/κ(1 − e^{−κL}) + b(1 − e^{−κL}(1 + κL))/κ².
    let (a, b, k): (f64, f64, f64) = (0.2, 0.7, 1.3);
    let e = (-k * len).exp();
    let i1 = a / k * (1.0 - e) + b * (1.0 - e * (1.0 + k * len)) / (k * k);
    // κ = c + d s, q = 0.5 κ: I = 0.5(1 − e^{−τ(L)}), τ(L) = cL + dL²/2.
    let (c, d): (f64, f64) = (0.1, 1.2);
    let tau = c * len + 0.5 * d * len * len;
    let i2 = 0.5 * (1.0 - (-tau).exp());
    vec![
        (
            Box::new(move |s| Sample::new([a + b * s; 3], k)),
            len,
            [i1, e],
        ),
        (
            Box::new(move |s| {
                let kappa = c + d * s;
                Sample::new([0.5 * kappa; 3], kappa)
            }),
            len,
            [i2, (-tau).exp()],
        ),
    ]
}

#[test]
fn standard_converges_at_second_order_on_ramps() {
    for (f, len, [exact, transparency]) in ramps() {
        let errors: Vec<f64> = [0.1, 0.05, 0.025]
            .iter()
            .map(|&h| {
                let r = integrate::standard(&[(0.0, len)], &std_params(h), &f);
                (r.color[0] - exact).abs()
            })
            .collect();
        for w in errors.windows(2) {
            let order = (w[0] / w[1]).log2();
            assert!((1.8..2.2).contains(&order), "order {order}, {errors:?}");
        }
        assert!(errors[2] < 1e-3 * exact);
        let r = integrate::standard(&[(0.0, len)], &std_params(0.01), &f);
        assert!(rel(r.transparency, transparency) < 1e-3);
    }
}

#[test]
fn adaptive_reaches_ctol_on_ramps() {
    for (f, len, [exact, _]) in ramps() {
        for ctol in [1e-2, 1e-3, 1e-4] {
            let mut ws = Workspace::new();
            let r = integrate::adaptive(&mut ws, &[(0.0, len)], &adaptive_params(1.0, ctol), &f);
            assert!(
                rel(r.color[0], exact) <= ctol,
                "ctol {ctol}: {r:?} vs {exact}"
            );
            assert!(r.passes >= 1);
        }
    }
}

/// A narrow Gaussian emission peak in a weakly absorbing medium:
/// `I = Aσ√(2π)·exp(−κ s0 + κ²σ²/2)` when the peak lies well inside `[0, 1]`.
fn gaussian() -> (impl Fn(f64) -> Sample, f64) {
    let (amp, s0, sigma, k) = (50.0, 0.523, 0.01, 0.8);
    let f = move |s: f64| {
        let g = amp * (-(s - s0) * (s - s0) / (2.0 * sigma * sigma)).exp();
        Sample::new([g; 3], k)
    };
    let exact = amp
        * sigma
        * (2.0 * std::f64::consts::PI).sqrt()
        * (-k * s0 + 0.5 * k * k * sigma * sigma).exp();
    (f, exact)
}

#[test]
fn adaptive_resolves_a_narrow_peak_within_ctol_with_fewer_evaluations() {
    let (f, exact) = gaussian();
    for ctol in [1e-2, 1e-3] {
        let mut ws = Workspace::new();
        let a = integrate::adaptive(&mut ws, &[(0.0, 1.0)], &adaptive_params(0.1, ctol), &f);
        let err = rel(a.color[0], exact);
        assert!(err <= ctol, "ctol {ctol}: error {err}");
        // The coarsest uniform step that is as accurate needs more evaluations.
        let mut h = 0.1;
        let standard = loop {
            let r = integrate::standard(&[(0.0, 1.0)], &std_params(h), &f);
            if rel(r.color[0], exact) <= err {
                break r;
            }
            h *= 0.5;
        };
        assert!(
            a.evaluations < standard.evaluations,
            "adaptive {} vs standard {} (step {h})",
            a.evaluations,
            standard.evaluations
        );
        // Refinement concentrates at the peak: the finest intervals lie near s0.
        let finest = ws.intervals().map(|i| i.2).max().unwrap_or(0);
        assert!(finest >= 3);
        for (l, r, d) in ws.intervals() {
            if d == finest {
                assert!(
                    (l - 0.523).abs() < 0.1 && (r - 0.523).abs() < 0.1,
                    "{l} {r}"
                );
            }
        }
    }
}

#[test]
fn refinement_evaluates_only_new_nodes() {
    let (f, _) = gaussian();
    let seen = RefCell::new(Vec::new());
    let counted = |s: f64| {
        seen.borrow_mut().push(s);
        f(s)
    };
    let mut ws = Workspace::new();
    let r = integrate::adaptive(&mut ws, &[(0.0, 1.0)], &adaptive_params(0.1, 1e-4), counted);
    let mut nodes = seen.into_inner();
    assert_eq!(nodes.len(), r.evaluations as usize);
    nodes.sort_by(f64::total_cmp);
    let before = nodes.len();
    // Within rounding: a node re-evaluated at a slightly different position counts too.
    nodes.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
    assert_eq!(nodes.len(), before, "a node was evaluated twice");
    let passes = ws.passes();
    assert!(passes.len() >= 3, "{passes:?}");
    assert_eq!(passes[0].evaluations, 2 * passes[0].intervals + 1);
    for w in passes.windows(2) {
        // One span: the discretisation has 2·intervals + 1 nodes.
        let new_nodes = 2 * (w[1].intervals - w[0].intervals);
        assert_eq!(w[1].evaluations, new_nodes, "{w:?}");
        assert_eq!(w[1].evaluations, 2 * w[1].refined);
    }
    // Every node ever evaluated is a node of the final discretisation.
    let mut fin: Vec<f64> = ws
        .intervals()
        .flat_map(|(l, r, _)| [l, 0.5 * (l + r), r])
        .collect();
    fin.sort_by(f64::total_cmp);
    fin.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
    assert_eq!(fin.len(), r.evaluations as usize);
}

#[test]
fn segment_behind_an_opaque_wall_is_not_refined() {
    // A bright narrow peak at s = 0.5 whose unweighted error dwarfs everything else, and
    // in front of it either nothing or an opaque wall (κ = 300 on [0.1, 0.2]: T = e^{−30}).
    let scene = |kappa: f64| {
        move |s: f64| {
            if (0.1..0.2).contains(&s) {
                return Sample::new([0.1 * kappa; 3], kappa);
            }
            let g = 5000.0 * (-(s - 0.5) * (s - 0.5) / (2.0 * 0.01 * 0.01)).exp();
            Sample::new([g; 3], 0.1)
        }
    };
    let depth_behind = |kappa: f64| {
        let mut ws = Workspace::new();
        integrate::adaptive(
            &mut ws,
            &[(0.0, 1.0)],
            &adaptive_params(0.05, 1e-2),
            scene(kappa),
        );
        ws.intervals()
            .filter(|&(l, _, _)| l >= 0.3)
            .map(|i| i.2)
            .max()
            .unwrap_or(0)
    };
    assert!(depth_behind(0.0) >= 3, "{}", depth_behind(0.0));
    assert_eq!(depth_behind(300.0), 0);
}

#[test]
fn early_termination_stops_both_modes() {
    let f = |_s: f64| Sample::new([1.0; 3], 5.0);
    let p = StandardParams {
        step: 0.01,
        min_transparency: 1e-2,
    };
    let r = integrate::standard(&[(0.0, 10.0)], &p, f);
    assert!(r.terminated && r.transparency < 1e-2);
    // ln(100)/5 ≈ 0.92 of the 10 units is needed.
    assert!(r.evaluations < 100, "{}", r.evaluations);
    let mut ws = Workspace::new();
    let a = integrate::adaptive(
        &mut ws,
        &[(0.0, 10.0)],
        &AdaptiveParams {
            min_transparency: 1e-2,
            ..adaptive_params(0.1, 1e-2)
        },
        f,
    );
    assert!(a.terminated && a.transparency < 1e-2, "{a:?}");
    assert!(ws.intervals().all(|i| i.1 <= 2.0));
}

/// The seed's first data set at a small size: `f(x) = 1/(|x|² + 10⁻³)` on `[−1, 1]³`.
fn peak(n: usize) -> Volume {
    let mut data = Vec::with_capacity(n * n * n);
    let c = |i: usize| -1.0 + 2.0 * i as f32 / (n - 1) as f32;
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let (x, y, z) = (c(i), c(j), c(k));
                data.push(1.0 / (x * x + y * y + z * z + 1e-3));
            }
        }
    }
    let s = 2.0 / (n - 1) as f32;
    Volume::new([n; 3], [s; 3], VoxelData::F32(data)).unwrap()
}

/// Nested semi-transparent shells around the peak.
fn peak_tf() -> TransferFunction {
    let p = |value, rgba| ControlPoint { value, rgba };
    TransferFunction::from_points(
        &[
            p(0.0, [0.0, 0.0, 0.0, 0.0]),
            p(2.0, [0.1, 0.2, 0.8, 0.0]),
            p(4.0, [0.2, 0.4, 1.0, 0.05]),
            p(20.0, [1.0, 0.6, 0.1, 0.15]),
            p(100.0, [1.0, 1.0, 0.8, 0.6]),
            p(1000.0, [1.0, 1.0, 1.0, 0.9]),
        ],
        1024,
    )
    .unwrap()
}

fn camera(v: &Volume, w: u32, h: u32) -> Camera {
    Camera::orbit(v.world_bounds(), Orbit::default(), w as f32 / h as f32)
}

#[test]
fn adaptive_peak_image_matches_a_ten_times_finer_standard_image() {
    let (v, tf) = (peak(48), peak_tf());
    let (w, h) = (64, 64);
    let scene = Scene::new(&v, &tf, camera(&v, w, h), w, h);
    let defaults = RenderOptions::default();
    let fine = scene
        .render(
            &RenderOptions {
                step: defaults.step / 10.0,
                min_transparency: 0.0,
                ..defaults
            },
            None,
        )
        .unwrap();
    let adaptive = scene
        .render(
            &RenderOptions {
                mode: Mode::Adaptive,
                ..defaults
            },
            None,
        )
        .unwrap();
    let standard = scene.render(&defaults, None).unwrap();
    let fine8 = fine.image.to_rgba8();
    let pa = psnr(&adaptive.image.to_rgba8(), &fine8).unwrap();
    let ps = psnr(&standard.image.to_rgba8(), &fine8).unwrap();
    assert!(pa >= 40.0, "adaptive PSNR {pa} dB (standard {ps} dB)");
    // The image is not blank: the test would pass trivially on black.
    let lit = fine.image.pixels.iter().filter(|p| p[3] > 0.1).count();
    assert!(lit > (w * h / 10) as usize, "{lit} lit pixels");

    // At equal (or better) error the standard mode needs more evaluations.
    let mut step = 4.0;
    let matched = loop {
        let r = scene
            .render(&RenderOptions { step, ..defaults }, None)
            .unwrap();
        let p = psnr(&r.image.to_rgba8(), &fine8).unwrap();
        if p >= pa || step < 0.05 {
            break r;
        }
        step *= 0.5;
    };
    assert!(
        adaptive.stats.evaluations < matched.stats.evaluations,
        "adaptive {} vs standard {} at step {step}",
        adaptive.stats.evaluations,
        matched.stats.evaluations
    );
}

#[test]
fn skipping_empty_blocks_keeps_the_image_and_saves_evaluations() {
    let v = peak(40);
    // Only the inner shells are visible, so that most blocks are empty.
    let p = |value, rgba| ControlPoint { value, rgba };
    let tf = TransferFunction::from_points(
        &[
            p(0.0, [0.0; 4]),
            p(30.0, [0.0; 4]),
            p(200.0, [1.0, 0.8, 0.5, 0.5]),
            p(1000.0, [1.0, 1.0, 1.0, 0.9]),
        ],
        1024,
    )
    .unwrap();
    let bricks = relevant_blocks(&v, &tf, 4);
    let occ = Occupancy::from_bricks(&bricks, v.cell_dims(), 4);
    assert!(occ.occupied_fraction() < 0.2, "{}", occ.occupied_fraction());
    let (w, h) = (48, 48);
    let plain = Scene::new(&v, &tf, camera(&v, w, h), w, h);
    let skipping = plain.with_skip(&occ);
    for mode in [Mode::Standard, Mode::Adaptive] {
        let opts = RenderOptions {
            mode,
            ..RenderOptions::default()
        };
        let a = plain.render(&opts, None).unwrap();
        let b = skipping.render(&opts, None).unwrap();
        let p = psnr(&a.image.to_rgba8(), &b.image.to_rgba8()).unwrap();
        assert!(p >= 45.0, "{mode}: PSNR {p}");
        assert!(
            2 * b.stats.evaluations < a.stats.evaluations,
            "{mode}: {} vs {}",
            b.stats.evaluations,
            a.stats.evaluations
        );
        assert!(b.stats.skipped_voxels > 0.5 * b.stats.clipped_voxels);
        assert!(b.stats.skip_blocks > 0 && a.stats.skip_blocks == 0);
    }
}

#[test]
fn reference_image_of_a_homogeneous_box_is_the_corrected_opacity() {
    // A constant box seen straight down the z axis: the centre ray crosses the full
    // depth L, so its colour is c·α' + (1 − α')·bg with α' = 1 − (1 − α)^(L/d0).
    let (n, s) = (9usize, 0.5f32);
    let v = Volume::new([n; 3], [s; 3], VoxelData::U8(vec![100; n * n * n])).unwrap();
    let (c, alpha) = ([0.9f32, 0.5, 0.2], 0.1f32);
    let tf = TransferFunction::from_points(
        &[ControlPoint {
            value: 0.0,
            rgba: [c[0], c[1], c[2], alpha],
        }],
        256,
    )
    .unwrap();
    let orbit = Orbit {
        azimuth_deg: 0.0,
        elevation_deg: 0.0,
        distance: 2.0,
    };
    let cam = Camera::orbit(v.world_bounds(), orbit, 1.0);
    let bg = [0.1, 0.2, 0.3];
    let img = reference_image(&v, &tf, &cam, 33, 33, bg).unwrap();
    let depth = (n - 1) as f32 * s;
    let a = 1.0 - (1.0 - alpha).powf(depth / s);
    let p = img.get(16, 16);
    for k in 0..3 {
        let expect = c[k] * a + (1.0 - a) * bg[k];
        assert!((p[k] - expect).abs() < 1e-3, "{p:?} channel {k}: {expect}");
    }
    assert!((p[3] - a).abs() < 1e-4);
    // A corner pixel misses the box and shows the background.
    assert_eq!(img.get(0, 0), [bg[0], bg[1], bg[2], 0.0]);
}

#[test]
fn row_zero_is_the_top() {
    // Only the upper half (y above the centre) is visible.
    let n = 17usize;
    let data: Vec<u8> = (0..n * n * n)
        .map(|i| if (i / n) % n > n / 2 { 200 } else { 0 })
        .collect();
    let v = Volume::new([n; 3], [1.0; 3], VoxelData::U8(data)).unwrap();
    let tf = TransferFunction::from_points(
        &[
            ControlPoint {
                value: 0.0,
                rgba: [0.0; 4],
            },
            ControlPoint {
                value: 200.0,
                rgba: [1.0, 1.0, 1.0, 0.5],
            },
        ],
        256,
    )
    .unwrap();
    let orbit = Orbit {
        azimuth_deg: 0.0,
        elevation_deg: 0.0,
        distance: 2.0,
    };
    let cam = Camera::orbit(v.world_bounds(), orbit, 1.0);
    let img = reference_image(&v, &tf, &cam, 32, 32, [0.0; 3]).unwrap();
    let row = |y: u32| (0..32).map(|x| img.get(x, y)[3]).sum::<f32>();
    assert!(row(12) > 1.0 && row(20) < 1e-3, "{} {}", row(12), row(20));
}

#[test]
fn bad_options_are_errors() {
    let v = peak(8);
    let tf = peak_tf();
    let scene = Scene::new(&v, &tf, camera(&v, 8, 8), 8, 8);
    for opts in [
        RenderOptions {
            step: 0.0,
            ..RenderOptions::default()
        },
        RenderOptions {
            ctol: f64::NAN,
            ..RenderOptions::default()
        },
        RenderOptions {
            min_transparency: 1.0,
            ..RenderOptions::default()
        },
    ] {
        assert!(scene.render(&opts, None).is_err());
    }
    let empty = Scene::new(&v, &tf, camera(&v, 8, 8), 0, 8);
    assert!(empty.render(&RenderOptions::default(), None).is_err());
}

#[test]
fn projections_of_a_constant_box_are_the_uncorrected_colormap() {
    let v = Volume::new([9, 8, 7], [1.0; 3], VoxelData::F32(vec![50.0; 9 * 8 * 7])).unwrap();
    let tf = peak_tf();
    let [r, g, b, a] = tf.lookup(50.0);
    let bg = [0.1, 0.2, 0.3];
    let (w, h) = (24, 20);
    for blend in [Blend::Mip, Blend::Minip] {
        let opts = RenderOptions {
            mode: Mode::Standard,
            step: 0.3,
            background: bg,
            blend,
            ..RenderOptions::default()
        };
        let img = Scene::new(&v, &tf, camera(&v, w, h), w, h)
            .render(&opts, None)
            .unwrap()
            .image;
        let mut hit = 0;
        for p in &img.pixels {
            if p[3] == 0.0 {
                assert_eq!(p[..3], bg, "a missed ray shows the background");
                continue;
            }
            hit += 1;
            // No opacity correction for the step or the path length.
            let want = [
                r * a + (1.0 - a) * bg[0],
                g * a + (1.0 - a) * bg[1],
                b * a + (1.0 - a) * bg[2],
                a,
            ];
            for c in 0..4 {
                assert!((p[c] - want[c]).abs() < 1e-5, "{blend}: {p:?} vs {want:?}");
            }
        }
        assert!(hit > 100, "{blend}: {hit} rays hit the box");
    }
}

#[test]
fn mip_is_at_least_minip_under_a_rising_opacity() {
    // peak_tf's opacity rises with the value, so α(max) ≥ α(min) on every ray.
    let (v, tf) = (peak(24), peak_tf());
    let (w, h) = (32, 32);
    let render = |blend| {
        let opts = RenderOptions {
            mode: Mode::Standard,
            step: 0.25,
            blend,
            ..RenderOptions::default()
        };
        Scene::new(&v, &tf, camera(&v, w, h), w, h)
            .render(&opts, None)
            .unwrap()
            .image
    };
    let (mip, minip) = (render(Blend::Mip), render(Blend::Minip));
    let mut strictly = 0;
    for (a, b) in mip.pixels.iter().zip(&minip.pixels) {
        assert!(a[3] >= b[3], "MIP α {} < minIP α {}", a[3], b[3]);
        strictly += (a[3] > b[3] + 0.1) as u32;
    }
    assert!(
        strictly > 20,
        "MIP and minIP barely differ ({strictly} pixels)"
    );
}
