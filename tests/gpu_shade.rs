//! Headlight shading (`--shade`, [`sparsevol::core::shade`]) on lavapipe with validation
//! on: the ghost texels hold the clamped volume; one brick and many small bricks give
//! the same shaded image (no seams: the gradient at a brick border is the whole
//! volume's); the GPU matches the shaded ray caster; shading without a ghost margin or
//! with a projection is refused.

mod gpu_common;

use gpu_common::*;
use sparsevol::core::bricking::prepare;
use sparsevol::core::metrics::psnr;
use sparsevol::core::raycast::{Mode, RenderOptions, Scene};
use sparsevol::core::shade::{NormalMatrix, Shading, normal_matrix_for_spacing};
use sparsevol::core::{
    AtlasLayout, Blend, BrickTree, Camera, ControlPoint, Orbit, TransferFunction, Volume,
    VoxelData, datasets,
};
use sparsevol::gpu::{Context, Error, Offscreen};

const W: u32 = 120;
const H: u32 = 100;

/// Strong lighting so that the shading is far from the unshaded picture.
fn shading() -> Shading {
    Shading {
        ambient: 0.15,
        diffuse: 0.75,
        specular: 0.4,
        shininess: 16.0,
    }
}

fn orbit() -> Orbit {
    Orbit {
        azimuth_deg: 35.0,
        elevation_deg: 25.0,
        distance: 1.4,
    }
}

/// The smooth test blob with unequal spacing, so the normal matrix matters.
fn anisotropic_blob() -> Volume {
    let v = smooth_u8([41, 37, 33]);
    let VoxelData::U8(d) = v.data() else {
        unreachable!("smooth_u8 is u8")
    };
    Volume::new(v.dims(), [1.0, 1.25, 0.8], VoxelData::U8(d.clone())).expect("volume")
}

/// A colormap that is nearly opaque above 110: a lit iso-surface-like shell.
fn shell_tf() -> TransferFunction {
    let p = |value, rgba| ControlPoint { value, rgba };
    TransferFunction::from_points(
        &[
            p(0.0, [0.0, 0.0, 0.0, 0.0]),
            p(90.0, [0.2, 0.5, 0.9, 0.0]),
            p(130.0, [0.9, 0.6, 0.3, 0.6]),
            p(255.0, [1.0, 0.95, 0.9, 0.9]),
        ],
        256,
    )
    .expect("valid colormap")
}

fn normals(v: &Volume) -> NormalMatrix {
    normal_matrix_for_spacing(v.spacing())
}

/// The GPU image of `volume` with `bricks`, shaded when `shade` is given.
#[allow(clippy::too_many_arguments)]
fn gpu_image(
    ctx: &Context,
    off: &mut Offscreen,
    volume: &Volume,
    tf: &TransferFunction,
    (tree, layout): (&BrickTree, &AtlasLayout),
    orbit: Orbit,
    slices: u32,
    shade: Option<Shading>,
) -> (image::RgbaImage, Camera) {
    let (w, h) = off.size();
    let (cam, geo) = view(volume, tree, layout, orbit, w as f32 / h as f32, slices);
    off.renderer_mut()
        .set_shading(shade.map(|s| (s, normals(volume))))
        .expect("shading");
    off.load(ctx, arc(volume.clone()), tf, &tree.bricks, layout)
        .expect("upload");
    off.draw(ctx, &geo, cam.view_projection(), [0.0; 3])
        .expect("draw");
    (off.read_image(ctx).expect("readback"), cam)
}

/// The shaded ray-cast reference (standard mode, 0.1-voxel steps, no termination).
fn reference(
    volume: &Volume,
    tf: &TransferFunction,
    cam: &Camera,
    shade: Shading,
) -> image::RgbaImage {
    let opts = RenderOptions {
        mode: Mode::Standard,
        step: 0.1,
        min_transparency: 0.0,
        background: [0.0; 3],
        shade: Some(shade),
        ..RenderOptions::default()
    };
    Scene::new(volume, tf, *cam, W, H)
        .render(&opts, None)
        .expect("reference")
        .image
        .to_rgba8()
}

fn max_difference(a: &image::RgbaImage, b: &image::RgbaImage) -> i32 {
    a.pixels()
        .zip(b.pixels())
        .flat_map(|(p, q)| (0..4).map(move |c| (p.0[c] as i32 - q.0[c] as i32).abs()))
        .max()
        .unwrap_or(0)
}

#[test]
fn ghost_texels_hold_the_clamped_volume() {
    let ctx = context();
    let volume = hashed_u16([23, 19, 17]);
    let mut off = Offscreen::new(&ctx, 16, 16).expect("offscreen");
    for max_samples in [4096, 7] {
        let (tree, layout) = full_bricks_margin(&volume, max_samples, 4096, 1);
        assert_eq!(layout.margin, 1);
        off.load(&ctx, arc(volume.clone()), &ramp_tf(), &tree.bricks, &layout)
            .expect("upload");
        // Every box — interior samples, ghosts inside the volume and replicated faces.
        assert_atlas_holds_bricks(&ctx, &mut off, &volume, &tree.bricks, &layout);
    }
    off.destroy(&ctx);
    finish(ctx);
}

#[test]
fn shaded_one_brick_and_many_bricks_agree_within_2_of_255() {
    let ctx = context();
    let volume = anisotropic_blob();
    let tf = shell_tf();
    let mut off = Offscreen::new(&ctx, W, H).expect("offscreen");
    let mut images = Vec::new();
    for (max_samples, atlas_max) in [(4096, 4096), (9, 4096), (9, 24)] {
        let (tree, layout) = full_bricks_margin(&volume, max_samples, atlas_max, 1);
        let (img, _) = gpu_image(
            &ctx,
            &mut off,
            &volume,
            &tf,
            (&tree, &layout),
            orbit(),
            160,
            Some(shading()),
        );
        eprintln!(
            "{} bricks in {} atlases",
            tree.bricks.len(),
            layout.atlases.len()
        );
        images.push(img);
    }
    let lit = images[0].pixels().filter(|p| p.0[3] > 100).count();
    assert!(lit > (W * H / 10) as usize, "nearly empty ({lit} pixels)");
    for other in &images[1..] {
        let worst = max_difference(&images[0], other);
        eprintln!("shaded, one vs many bricks: max channel difference {worst}/255");
        assert!(worst <= 2, "max channel difference {worst}/255");
    }
    // The shading is visible: the unshaded picture is far from the shaded one.
    let (tree, layout) = full_bricks_margin(&volume, 4096, 4096, 1);
    let (flat, _) = gpu_image(
        &ctx,
        &mut off,
        &volume,
        &tf,
        (&tree, &layout),
        orbit(),
        160,
        None,
    );
    let p = psnr(&flat, &images[0]).expect("same size");
    eprintln!("shaded vs unshaded: {p:.1} dB");
    assert!(p < 30.0, "shading changed little: {p:.1} dB");
    off.destroy(&ctx);
    finish(ctx);
}

#[test]
fn shaded_gpu_matches_the_shaded_ray_caster() {
    let ctx = context();
    let volume = anisotropic_blob();
    let mut off = Offscreen::new(&ctx, W, H).expect("offscreen");
    let (tree, layout) = full_bricks_margin(&volume, 13, 4096, 1);
    for (name, tf) in [("shell", shell_tf()), ("ramp", ramp_tf())] {
        let (gpu, cam) = gpu_image(
            &ctx,
            &mut off,
            &volume,
            &tf,
            (&tree, &layout),
            orbit(),
            500,
            Some(shading()),
        );
        let want = reference(&volume, &tf, &cam, shading());
        let p = psnr(&gpu, &want).expect("same size");
        eprintln!(
            "{name}: shaded GPU ({} bricks) vs shaded ray caster: {p:.1} dB, max difference {}/255",
            tree.bricks.len(),
            max_difference(&gpu, &want)
        );
        assert!(
            p >= SHADED_PSNR_DB,
            "{name}: PSNR {p:.1} dB < {SHADED_PSNR_DB} dB"
        );
        // The comparison can fail: the unshaded ray caster is far from it.
        let flat = sparsevol::core::raycast::reference_image(&volume, &tf, &cam, W, H, [0.0; 3])
            .expect("reference")
            .to_rgba8();
        let q = psnr(&gpu, &flat).expect("same size");
        eprintln!("{name}: shaded GPU vs unshaded ray caster: {q:.1} dB");
        assert!(q < SHADED_PSNR_DB - 5.0, "{name}: {q:.1} dB");
    }
    off.destroy(&ctx);
    finish(ctx);
}

/// Threshold of the shaded comparisons (the unshaded ones ask for 40 dB; measured on
/// lavapipe: 55.7–64.5 dB).
const SHADED_PSNR_DB: f64 = 45.0;

#[test]
fn shaded_amr_bricks_of_the_molecule_match_the_ray_caster() {
    let ctx = context();
    let volume = datasets::generate("molecule", 0.25, 1, &|_, _| {}).expect("molecule");
    let tf = datasets::default_colormap("molecule", &volume).expect("colormap");
    let (pyramid, mut opts) = amr_setup(&volume);
    opts.alpha_thres = 0.0;
    opts.pack.margin = 1;
    let p = prepare(&volume, &pyramid, &tf, &opts).expect("bricks");
    assert!(p.tree.bricks.len() > 3);
    assert_eq!(p.layout.margin, 1);
    let mut off = Offscreen::new(&ctx, W, H).expect("offscreen");
    let (gpu, cam) = gpu_image(
        &ctx,
        &mut off,
        &volume,
        &tf,
        (&p.tree, &p.layout),
        Orbit::default(),
        600,
        Some(Shading::default()),
    );
    let want = reference(&volume, &tf, &cam, Shading::default());
    let db = psnr(&gpu, &want).expect("same size");
    eprintln!(
        "molecule 0.25, {} AMR bricks, shaded vs shaded ray caster: {db:.1} dB",
        p.tree.bricks.len()
    );
    assert!(
        db >= SHADED_PSNR_DB,
        "PSNR {db:.1} dB < {SHADED_PSNR_DB} dB"
    );
    off.destroy(&ctx);
    finish(ctx);
}

#[test]
fn shading_needs_a_ghost_margin_and_composite_blending() {
    let ctx = context();
    let volume = smooth_u8([17, 17, 17]);
    let (tree, layout) = full_bricks(&volume, 4096, 4096);
    let mut off = Offscreen::new(&ctx, 32, 32).expect("offscreen");
    off.renderer_mut()
        .set_shading(Some((shading(), normals(&volume))))
        .expect("shading");
    off.load(&ctx, arc(volume.clone()), &ramp_tf(), &tree.bricks, &layout)
        .expect("upload");
    let (cam, geo) = view(&volume, &tree, &layout, orbit(), 1.0, 32);
    match off.draw(&ctx, &geo, cam.view_projection(), [0.0; 3]) {
        Err(Error::Invalid { field, message }) => {
            assert_eq!(field, "shading");
            assert!(message.contains("margin"), "{message}");
        }
        Err(e) => panic!("expected Invalid, got {e}"),
        Ok(_) => panic!("shading drew bricks without ghost texels"),
    }
    // Out-of-range coefficients name themselves.
    let bad = Shading {
        shininess: 0.0,
        ..shading()
    };
    let e = off
        .renderer_mut()
        .set_shading(Some((bad, normals(&volume))))
        .unwrap_err()
        .to_string();
    assert!(e.contains("shininess"), "{e}");
    off.destroy(&ctx);
    let mut mip = Offscreen::with_blend(&ctx, 32, 32, Blend::Mip).expect("mip offscreen");
    match mip
        .renderer_mut()
        .set_shading(Some((shading(), normals(&volume))))
    {
        Err(Error::Unsupported(m)) => assert!(m.contains("composite"), "{m}"),
        other => panic!("expected Unsupported, got {other:?}"),
    }
    mip.destroy(&ctx);
    finish(ctx);
}
