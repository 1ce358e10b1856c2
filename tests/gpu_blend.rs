//! Blend modes on the slicing path against the ray caster (SPEC §12), on lavapipe with
//! validation on: composite, MIP and minIP drawn from AMR bricks whose relevance
//! follows the mode ([`sparsevol::core::blend::relevance_colormap`]), each ≥ 40 dB
//! against the ray-cast reference (projections over the whole volume, composite over
//! the bricks' cells); the colormaps are not
//! monotone in colour; a MIP is not the composite picture.

mod gpu_common;

use gpu_common::*;
use sparsevol::core::blend::relevance_colormap;
use sparsevol::core::bricking::prepare;
use sparsevol::core::metrics::psnr;
use sparsevol::core::raycast::render::REFERENCE_STEP;
use sparsevol::core::raycast::{Mode, Occupancy, RenderOptions, Scene, reference_image_blend};
use sparsevol::core::relevance::DEFAULT_ALPHA_THRES;
use sparsevol::core::{Blend, ControlPoint, Orbit, TransferFunction, Volume, VoxelData};
use sparsevol::gpu::{Context, Offscreen};

const W: u32 = 120;
const H: u32 = 100;

/// Hue runs blue → green → red → white (not monotone in any channel but alpha's
/// partner), opacity a hat over the middle values.
fn hue_tf(alpha: [f32; 4]) -> TransferFunction {
    let p = |value, rgba| ControlPoint { value, rgba };
    TransferFunction::from_points(
        &[
            p(0.0, [0.1, 0.2, 1.0, alpha[0]]),
            p(70.0, [0.0, 1.0, 0.2, alpha[1]]),
            p(150.0, [1.0, 0.1, 0.0, alpha[2]]),
            p(255.0, [0.2, 0.2, 0.9, alpha[3]]),
        ],
        256,
    )
    .expect("valid colormap")
}

struct Drawn {
    gpu: image::RgbaImage,
    reference: image::RgbaImage,
    bricks: usize,
    cells_dropped: bool,
}

/// AMR bricks for `blend`, the GPU image and the ray-cast reference.
fn draw(ctx: &Context, volume: &Volume, tf: &TransferFunction, blend: Blend) -> Drawn {
    let (pyramid, mut opts) = amr_setup(volume);
    opts.alpha_thres = DEFAULT_ALPHA_THRES;
    let relevance_tf = relevance_colormap(tf, blend, opts.alpha_thres);
    let p = prepare(volume, &pyramid, &relevance_tf, &opts).expect("bricks");
    assert!(!p.tree.bricks.is_empty());
    let brick_cells: u64 = p.tree.bricks.iter().map(|b| b.cells.volume()).sum();
    let all_cells: u64 = volume.cell_dims().iter().map(|&n| n as u64).product();
    let orbit = Orbit {
        azimuth_deg: 35.0,
        elevation_deg: 25.0,
        distance: 1.5,
    };
    let (cam, geo) = view(volume, &p.tree, &p.layout, orbit, W as f32 / H as f32, 600);
    let bg = [0.05, 0.05, 0.1];
    let mut off = Offscreen::with_blend(ctx, W, H, blend).expect("offscreen");
    off.load(ctx, arc(volume.clone()), tf, &p.tree.bricks, &p.layout)
        .expect("upload");
    off.draw(ctx, &geo, cam.view_projection(), bg)
        .expect("draw");
    let gpu = off.read_image(ctx).expect("readback");
    off.destroy(ctx);
    assert_clean(ctx);
    let reference = if blend == Blend::Composite {
        // Composite integrates the dropped cells' small opacities too: compare over
        // the bricks' cells, as `reference_image` documents.
        let occ = Occupancy::from_bricks(&p.tree.bricks, volume.cell_dims(), 1);
        let opts = RenderOptions {
            mode: Mode::Standard,
            step: REFERENCE_STEP,
            min_transparency: 0.0,
            background: bg,
            ..RenderOptions::default()
        };
        Scene::new(volume, tf, cam, W, H)
            .with_skip(&occ)
            .render(&opts, None)
            .expect("reference")
            .image
    } else {
        // Projections: the whole volume; a ray whose extreme lies in dropped cells is
        // below the threshold either way (SPEC §12).
        reference_image_blend(volume, tf, &cam, (W, H), bg, blend).expect("reference")
    }
    .to_rgba8();
    Drawn {
        gpu,
        reference,
        bricks: p.tree.bricks.len(),
        cells_dropped: brick_cells < all_cells,
    }
}

#[test]
fn every_blend_mode_matches_the_ray_caster_on_amr_bricks() {
    let ctx = context();
    let volume = smooth_u8([41, 37, 33]);
    // minIP looks at the dark blob of the inverted volume.
    let inverted = match volume.data() {
        VoxelData::U8(d) => Volume::new(
            volume.dims(),
            volume.spacing(),
            VoxelData::U8(d.iter().map(|&v| 255 - v).collect()),
        )
        .expect("inverted volume"),
        _ => unreachable!("smooth_u8 is u8"),
    };
    let cases = [
        (Blend::Composite, hue_tf([0.0, 0.02, 0.1, 0.3])),
        // MIP: visible from ~70 up, with a hue that is not monotone.
        (Blend::Mip, hue_tf([0.0, 0.05, 0.9, 0.6])),
        // minIP: visible at the low values only.
        (Blend::Minip, hue_tf([0.9, 0.6, 0.0, 0.0])),
    ];
    let mut images = Vec::new();
    for (blend, tf) in &cases {
        let v = if *blend == Blend::Minip {
            &inverted
        } else {
            &volume
        };
        let d = draw(&ctx, v, tf, *blend);
        let bad = d
            .gpu
            .pixels()
            .zip(d.reference.pixels())
            .filter(|(a, b)| (0..3).any(|c| a.0[c].abs_diff(b.0[c]) > 8))
            .count();
        let p = psnr(&d.gpu, &d.reference).expect("same size");
        eprintln!(
            "{blend}: {} AMR bricks (cells dropped: {}), GPU vs ray caster {p:.1} dB, \
             {bad} pixels off by more than 8",
            d.bricks, d.cells_dropped
        );
        assert!(p >= 40.0, "{blend}: PSNR {p:.1} dB < 40 dB");
        // The pictures show something (not only the background).
        let lit = d
            .gpu
            .pixels()
            .filter(|px| px.0[0] > 40 || px.0[1] > 40 || px.0[2] > 60)
            .count();
        assert!(
            lit > 500,
            "{blend}: only {lit} pixels differ from the background"
        );
        if blend.is_projection() {
            assert!(d.cells_dropped, "{blend}: relevance kept every cell");
        }
        images.push(d.gpu);
    }
    // A MIP is not the composite picture, with the same colormap too.
    let mip_of_composite_tf = draw(&ctx, &volume, &cases[0].1, Blend::Mip);
    let p = psnr(&mip_of_composite_tf.gpu, &images[0]).expect("same size");
    eprintln!("MIP vs composite, same colormap: {p:.1} dB");
    assert!(p < 30.0, "MIP and composite pictures agree to {p:.1} dB");
    let p = psnr(&images[1], &images[2]).expect("same size");
    assert!(p < 30.0, "MIP and minIP pictures agree to {p:.1} dB");
    finish(ctx);
}
