//! The ray caster's public entry points as the GPU tests use them: the reference image
//! is converged well below their 40 dB tolerance, and the metrics tell images apart.

use sparsevol::core::camera::{Camera, Orbit};
use sparsevol::core::metrics::{psnr, ssim};
use sparsevol::core::raycast::{Mode, RenderOptions, Scene, reference_image};
use sparsevol::core::transfer::{ControlPoint, TransferFunction};
use sparsevol::core::volume::{Volume, VoxelData};

/// `f(x) = 1/(|x|² + 10⁻³)` on `[−1, 1]³`, stored as u8 after a log mapping.
fn peak_u8(n: usize) -> Volume {
    let c = |i: usize| -1.0 + 2.0 * i as f32 / (n - 1) as f32;
    let mut data = Vec::with_capacity(n * n * n);
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let f = 1.0 / (c(i).powi(2) + c(j).powi(2) + c(k).powi(2) + 1e-3);
                // ln f spans about [-1.1, 6.9]; map to 0..255.
                data.push(((f.ln() + 1.1) / 8.0 * 255.0).clamp(0.0, 255.0) as u8);
            }
        }
    }
    Volume::new([n; 3], [2.0 / (n - 1) as f32; 3], VoxelData::U8(data)).unwrap()
}

fn tf() -> TransferFunction {
    let p = |value, rgba| ControlPoint { value, rgba };
    TransferFunction::from_points(
        &[
            p(0.0, [0.0; 4]),
            p(60.0, [0.1, 0.3, 0.9, 0.0]),
            p(120.0, [0.2, 0.6, 1.0, 0.08]),
            p(200.0, [1.0, 0.7, 0.2, 0.3]),
            p(255.0, [1.0, 1.0, 1.0, 0.8]),
        ],
        256,
    )
    .unwrap()
}

#[test]
fn reference_is_converged_far_below_the_gpu_tolerance() {
    let v = peak_u8(40);
    let tf = tf();
    let (w, h) = (48, 40);
    let cam = Camera::orbit(v.world_bounds(), Orbit::default(), w as f32 / h as f32);
    let bg = [0.05, 0.05, 0.1];
    let reference = reference_image(&v, &tf, &cam, w, h, bg).unwrap().to_rgba8();
    // Halving the step changes the reference by far less than 40 dB would allow.
    let finer = Scene::new(&v, &tf, cam, w, h)
        .render(
            &RenderOptions {
                mode: Mode::Standard,
                step: 0.05,
                min_transparency: 0.0,
                background: bg,
                ..RenderOptions::default()
            },
            None,
        )
        .unwrap()
        .image
        .to_rgba8();
    let p = psnr(&reference, &finer).unwrap();
    assert!(p >= 50.0, "reference vs half step: {p} dB");
    // A visibly different picture (another viewpoint) is far below the tolerance.
    let other = Camera::orbit(
        v.world_bounds(),
        Orbit {
            azimuth_deg: 120.0,
            elevation_deg: -40.0,
            distance: 1.2,
        },
        w as f32 / h as f32,
    );
    let moved = reference_image(&v, &tf, &other, w, h, bg)
        .unwrap()
        .to_rgba8();
    assert!(psnr(&reference, &moved).unwrap() < 30.0);
    assert!(ssim(&reference, &moved).unwrap() < ssim(&reference, &finer).unwrap());
    assert_eq!(reference.dimensions(), (w, h));
}
