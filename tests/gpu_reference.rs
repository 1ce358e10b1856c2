//! The GPU slice renderer against the software ray caster's reference image (SPEC §9:
//! a high-sample-rate run of the ray caster is the reference for the GPU path), on
//! lavapipe with validation on. Threshold: PSNR ≥ 40 dB.

mod gpu_common;

use gpu_common::*;
use sparsevol::core::bricking::prepare;
use sparsevol::core::metrics::psnr;
use sparsevol::core::raycast::reference_image;
use sparsevol::core::{Orbit, datasets};
use sparsevol::gpu::Offscreen;

const W: u32 = 120;
const H: u32 = 100;

/// The GPU image of `volume` drawn with `tree`'s bricks packed as `layout`.
fn gpu_image(
    ctx: &sparsevol::gpu::Context,
    volume: &sparsevol::core::Volume,
    tf: &sparsevol::core::TransferFunction,
    (tree, layout): (&sparsevol::core::BrickTree, &sparsevol::core::AtlasLayout),
    orbit: Orbit,
    slices: u32,
    bg: [f32; 3],
) -> (image::RgbaImage, sparsevol::core::Camera) {
    let (cam, geo) = view(volume, tree, layout, orbit, W as f32 / H as f32, slices);
    let mut off = Offscreen::new(ctx, W, H).expect("offscreen");
    off.load(ctx, arc(volume.clone()), tf, &tree.bricks, layout)
        .expect("upload");
    off.draw(ctx, &geo, cam.view_projection(), bg)
        .expect("draw");
    let img = off.read_image(ctx).expect("readback");
    off.destroy(ctx);
    (img, cam)
}

#[test]
fn gpu_matches_the_ray_cast_reference() {
    let ctx = context();
    let volume = smooth_u8([41, 37, 33]);
    let tf = ramp_tf();
    let bg = [0.05, 0.05, 0.1];
    let (tree, layout) = full_bricks(&volume, 13, 4096);
    for orbit in [
        Orbit {
            azimuth_deg: 30.0,
            elevation_deg: 20.0,
            distance: 1.6,
        },
        Orbit {
            azimuth_deg: 200.0,
            elevation_deg: -40.0,
            distance: 1.3,
        },
    ] {
        let (gpu, cam) = gpu_image(&ctx, &volume, &tf, (&tree, &layout), orbit, 500, bg);
        let reference = reference_image(&volume, &tf, &cam, W, H, bg)
            .expect("reference")
            .to_rgba8();
        let p = psnr(&gpu, &reference).expect("same size");
        eprintln!(
            "{orbit:?}: GPU ({} bricks) vs ray-cast reference: {p:.1} dB",
            tree.bricks.len()
        );
        assert!(p >= 40.0, "PSNR {p:.1} dB < 40 dB");
        // The comparison can fail: another view is far from this reference.
        let other = Orbit {
            azimuth_deg: orbit.azimuth_deg + 90.0,
            ..orbit
        };
        let (moved, _) = gpu_image(&ctx, &volume, &tf, (&tree, &layout), other, 500, bg);
        assert!(psnr(&moved, &reference).expect("same size") < 30.0);
    }
    finish(ctx);
}

#[test]
fn amr_bricks_of_a_built_in_data_set_match_the_reference() {
    let ctx = context();
    let volume = datasets::generate("molecule", 0.25, 1, &|_, _| {}).expect("molecule");
    let tf = datasets::default_colormap("molecule", &volume).expect("colormap");
    let (pyramid, mut opts) = amr_setup(&volume);
    // Threshold 0: every cell with any opacity is in a brick, so the image is complete.
    opts.alpha_thres = 0.0;
    let p = prepare(&volume, &pyramid, &tf, &opts).expect("bricks");
    assert!(p.tree.bricks.len() > 3);
    let bg = [0.0; 3];
    let (gpu, cam) = gpu_image(
        &ctx,
        &volume,
        &tf,
        (&p.tree, &p.layout),
        Orbit::default(),
        600,
        bg,
    );
    let reference = reference_image(&volume, &tf, &cam, W, H, bg)
        .expect("reference")
        .to_rgba8();
    let psnr_db = psnr(&gpu, &reference).expect("same size");
    eprintln!(
        "molecule 0.25, {} AMR bricks vs reference: {psnr_db:.1} dB",
        p.tree.bricks.len()
    );
    assert!(psnr_db >= 40.0, "PSNR {psnr_db:.1} dB < 40 dB");
    finish(ctx);
}
