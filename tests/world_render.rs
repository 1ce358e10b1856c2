//! The render path in world space (SPEC §13) on lavapipe with validation on: a volume
//! and its mirror image (samples flipped along y, the y direction column negated, the
//! origin moved so the world content is the same) render alike on the GPU and in the
//! ray caster; an oblique, anisotropic affine (with and without a mirror) matches the
//! ray-cast reference at the threshold of `gpu_reference.rs` (PSNR ≥ 40 dB).

mod gpu_common;

use glam::DMat4;
use gpu_common::*;
use sparsevol::core::frame::{FrameScene, Slicing, slice_frame};
use sparsevol::core::metrics::psnr;
use sparsevol::core::raycast::reference_image;
use sparsevol::core::{Camera, Orbit, TransferFunction, Volume, VoxelData, world};
use sparsevol::gpu::{Context, Offscreen};

const W: u32 = 120;
const H: u32 = 100;

/// Mirror images must agree to this PSNR (GPU and ray caster alike): the same world
/// planes cut the same trilinear field, so only rounding differs.
const MIRROR_DB: f64 = 45.0;

/// A u8 volume with no symmetry: an off-centre blob, a second smaller one and ramps
/// along y and z.
fn lopsided(n: [usize; 3], spacing: [f32; 3]) -> Volume {
    let mut v = Vec::with_capacity(n[0] * n[1] * n[2]);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let p = [i, j, k].map(|x| x as f32);
                let blob = |c: [f32; 3], r: f32| {
                    let r2: f32 = (0..3)
                        .map(|a| ((p[a] - c[a] * n[a] as f32) / (r * n[a] as f32)).powi(2))
                        .sum();
                    (-r2).exp()
                };
                let f = 190.0 * blob([0.4, 0.62, 0.45], 0.3)
                    + 150.0 * blob([0.7, 0.25, 0.7], 0.12)
                    + 30.0 * p[1] / n[1] as f32
                    + 15.0 * p[2] / n[2] as f32;
                v.push(f.round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    Volume::new(n, spacing, VoxelData::U8(v)).expect("valid test volume")
}

/// `v` with its samples flipped along y and the affine mirrored so that every sample
/// keeps its world position.
fn mirror_y(v: &Volume) -> Volume {
    let [nx, ny, nz] = v.dims();
    let VoxelData::U8(d) = v.data() else {
        panic!("u8 test volume")
    };
    let mut out = Vec::with_capacity(d.len());
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                out.push(d[v.index(i, ny - 1 - j, k)]);
            }
        }
    }
    let mut m = Volume::new(v.dims(), v.spacing(), VoxelData::U8(out)).unwrap();
    let a = v.world_from_voxel();
    let cols = [
        a.x_axis.truncate(),
        -a.y_axis.truncate(),
        a.z_axis.truncate(),
    ];
    let origin = a.w_axis.truncate() + a.y_axis.truncate() * (ny - 1) as f64;
    m.set_world_from_voxel(world::from_columns(
        cols.map(|c| c.to_array()),
        origin.to_array(),
    ))
    .unwrap();
    m
}

/// The GPU image of `volume` (full bricks of at most 13 samples) seen by `cam`.
fn gpu_image(
    ctx: &Context,
    volume: &Volume,
    tf: &TransferFunction,
    cam: &Camera,
    slices: u32,
    bg: [f32; 3],
) -> image::RgbaImage {
    let (tree, layout) = full_bricks(volume, 13, 4096);
    assert!(tree.bricks.len() > 4, "several bricks: the order matters");
    gpu_image_of(ctx, volume, tf, (&tree, &layout), cam, slices, bg)
}

/// The GPU image of `volume` drawn with `tree`'s bricks packed as `layout`.
fn gpu_image_of(
    ctx: &Context,
    volume: &Volume,
    tf: &TransferFunction,
    (tree, layout): (&sparsevol::core::BrickTree, &sparsevol::core::AtlasLayout),
    cam: &Camera,
    slices: u32,
    bg: [f32; 3],
) -> image::RgbaImage {
    let geo = slice_frame(
        &FrameScene::new(volume, tree, layout),
        cam,
        Slicing::Count(slices),
    );
    let mut off = Offscreen::new(ctx, W, H).expect("offscreen");
    off.load(ctx, arc(volume.clone()), tf, &tree.bricks, layout)
        .expect("upload");
    off.draw(ctx, &geo, cam.view_projection(), bg)
        .expect("draw");
    let img = off.read_image(ctx).expect("readback");
    off.destroy(ctx);
    img
}

fn orbits() -> [Orbit; 2] {
    [
        Orbit::default(),
        Orbit {
            azimuth_deg: 200.0,
            elevation_deg: -40.0,
            distance: 1.3,
        },
    ]
}

#[test]
fn a_volume_and_its_mirror_image_render_alike() {
    let ctx = context();
    let v = lopsided([33, 29, 25], [1.0, 1.3, 0.8]);
    let m = mirror_y(&v);
    assert!(!world::preserves_orientation(&m.world_from_voxel()));
    assert_eq!(v.world_bounds(), m.world_bounds());
    // The control: the flipped samples without the mirrored affine are another
    // picture, so the comparisons below can fail.
    let mut flipped = m.clone();
    flipped
        .set_world_from_voxel(world::spacing_diagonal(v.spacing()))
        .unwrap();
    let tf = ramp_tf();
    let bg = [0.05, 0.05, 0.1];
    for orbit in orbits() {
        let cam = Camera::orbit(v.world_bounds(), orbit, W as f32 / H as f32);
        let a = gpu_image(&ctx, &v, &tf, &cam, 400, bg);
        let b = gpu_image(&ctx, &m, &tf, &cam, 400, bg);
        let c = gpu_image(&ctx, &flipped, &tf, &cam, 400, bg);
        let p = psnr(&a, &b).unwrap();
        let control = psnr(&a, &c).unwrap();
        let ra = reference_image(&v, &tf, &cam, W, H, bg).unwrap().to_rgba8();
        let rb = reference_image(&m, &tf, &cam, W, H, bg).unwrap().to_rgba8();
        let pr = psnr(&ra, &rb).unwrap();
        eprintln!(
            "{orbit:?}: mirror GPU {p:.1} dB, ray caster {pr:.1} dB; un-mirrored flip \
             {control:.1} dB; GPU vs reference {:.1} dB",
            psnr(&b, &rb).unwrap()
        );
        assert!(
            p >= MIRROR_DB,
            "GPU: mirror image at {p:.1} dB < {MIRROR_DB}"
        );
        assert!(
            pr >= MIRROR_DB,
            "ray caster: mirror at {pr:.1} dB < {MIRROR_DB}"
        );
        assert!(
            control < 30.0,
            "the flip alone is {control:.1} dB: test too weak"
        );
        assert!(psnr(&b, &rb).unwrap() >= 40.0, "mirrored GPU vs reference");
    }
    finish(ctx);
}

/// Rotated 30° about z then 20° about x, columns scaled 0.9, 1.4, 0.7, the z column
/// negated when `mirror`, origin far from 0.
fn oblique(mirror: bool) -> DMat4 {
    let r = glam::DMat3::from_rotation_x(20f64.to_radians())
        * glam::DMat3::from_rotation_z(30f64.to_radians());
    let cols = [
        (r.x_axis * 0.9).to_array(),
        (r.y_axis * 1.4).to_array(),
        (r.z_axis * if mirror { -0.7 } else { 0.7 }).to_array(),
    ];
    world::from_columns(cols, [-120.0, 85.5, 40.25])
}

#[test]
fn an_oblique_anisotropic_affine_matches_the_ray_cast_reference() {
    let ctx = context();
    let tf = ramp_tf();
    let bg = [0.05, 0.05, 0.1];
    let plain = lopsided([31, 27, 23], [0.9, 1.4, 0.7]);
    for mirror in [false, true] {
        let mut v = plain.clone();
        v.set_world_from_voxel(oblique(mirror)).unwrap();
        assert_eq!(world::preserves_orientation(&v.world_from_voxel()), !mirror);
        for orbit in orbits() {
            let cam = Camera::orbit(v.world_bounds(), orbit, W as f32 / H as f32);
            let gpu = gpu_image(&ctx, &v, &tf, &cam, 500, bg);
            let reference = reference_image(&v, &tf, &cam, W, H, bg).unwrap().to_rgba8();
            let p = psnr(&gpu, &reference).unwrap();
            // The control: the same samples on the spacing diagonal, moved to the
            // oblique volume's centre, seen by the same camera, are another picture.
            let mut axis = plain.clone();
            let (lo, hi) = v.world_bounds();
            let (plo, phi) = plain.world_bounds();
            let shift = [0, 1, 2].map(|a| 0.5 * ((lo[a] + hi[a]) - (plo[a] + phi[a])) as f64);
            axis.set_world_from_voxel(
                DMat4::from_translation(glam::DVec3::from(shift))
                    * world::spacing_diagonal(plain.spacing()),
            )
            .unwrap();
            let other = reference_image(&axis, &tf, &cam, W, H, bg)
                .unwrap()
                .to_rgba8();
            let control = psnr(&other, &reference).unwrap();
            eprintln!(
                "mirror {mirror} {orbit:?}: oblique GPU vs reference {p:.1} dB; \
                 axis-aligned control {control:.1} dB"
            );
            assert!(p >= 40.0, "PSNR {p:.1} dB < 40 dB");
            assert!(
                control < 30.0,
                "control {control:.1} dB: the affine changes nothing?"
            );
        }
    }
    finish(ctx);
}

/// AMR bricks (cells below the threshold left out) of an oblique, mirrored volume: the
/// GPU image against the ray caster skipping exactly the cells outside the bricks (its
/// spans are found in voxel space along the mapped ray), ≥ 40 dB.
#[test]
fn amr_bricks_and_empty_space_skipping_under_an_oblique_affine() {
    use sparsevol::core::bricking::prepare;
    use sparsevol::core::raycast::render::REFERENCE_STEP;
    use sparsevol::core::raycast::{Mode, Occupancy, RenderOptions, Scene};
    let ctx = context();
    let tf = band_tf(90.0, 200.0);
    let bg = [0.0; 3];
    let mut v = lopsided([31, 27, 23], [0.9, 1.4, 0.7]);
    v.set_world_from_voxel(oblique(true)).unwrap();
    let (pyramid, opts) = amr_setup(&v);
    let p = prepare(&v, &pyramid, &tf, &opts).unwrap();
    let covered = p.tree.covered_cells() as f64 / v.cell_count() as f64;
    assert!(
        p.tree.bricks.len() > 3 && covered < 0.9,
        "{} bricks, {covered}",
        p.tree.bricks.len()
    );
    let occupancy = Occupancy::from_bricks(&p.tree.bricks, v.cell_dims(), 1);
    for orbit in orbits() {
        let cam = Camera::orbit(v.world_bounds(), orbit, W as f32 / H as f32);
        let gpu = gpu_image_of(&ctx, &v, &tf, (&p.tree, &p.layout), &cam, 500, bg);
        let ro = RenderOptions {
            mode: Mode::Standard,
            step: REFERENCE_STEP,
            min_transparency: 0.0,
            background: bg,
            ..RenderOptions::default()
        };
        let reference = Scene::new(&v, &tf, cam, W, H)
            .with_skip(&occupancy)
            .render(&ro, None)
            .unwrap();
        assert!(reference.stats.skipped_voxels > 0.0, "nothing skipped");
        let pdb = psnr(&gpu, &reference.image.to_rgba8()).unwrap();
        eprintln!(
            "{orbit:?}: {} AMR bricks ({:.0}% of the cells), oblique mirrored, GPU vs skipping \
             ray caster {pdb:.1} dB",
            p.tree.bricks.len(),
            100.0 * covered
        );
        assert!(pdb >= 40.0, "PSNR {pdb:.1} dB < 40 dB");
    }
    finish(ctx);
}

/// Headlight shading through a mirrored affine: the normals must go through the inverse
/// transpose of the affine (`shade::normal_from_affine`), so the mirror image lights
/// alike on both paths; the spacing diagonal alone (the y flip forgotten) lights the
/// mirror differently, which shows the comparison can fail.
#[test]
fn a_shaded_volume_and_its_mirror_image_light_alike() {
    use sparsevol::core::raycast::{Mode, RenderOptions, Scene};
    use sparsevol::core::shade::{NormalMatrix, Shading, normal_from_affine};
    let ctx = context();
    let v = lopsided([33, 29, 25], [1.0, 1.3, 0.8]);
    let m = mirror_y(&v);
    let tf = ramp_tf();
    let shading = Shading {
        ambient: 0.1,
        diffuse: 0.8,
        specular: 0.5,
        shininess: 12.0,
    };
    let (w, h) = (W, H);
    let orbit = Orbit {
        azimuth_deg: 40.0,
        elevation_deg: 30.0,
        distance: 1.4,
    };
    let cam = Camera::orbit(v.world_bounds(), orbit, w as f32 / h as f32);
    let mut off = Offscreen::new(&ctx, w, h).expect("offscreen");
    let mut gpu = |vol: &Volume, n: NormalMatrix| {
        let (tree, layout) = full_bricks_margin(vol, 13, 4096, 1);
        let geo = slice_frame(
            &FrameScene::new(vol, &tree, &layout),
            &cam,
            Slicing::Count(300),
        );
        off.renderer_mut()
            .set_shading(Some((shading, n)))
            .expect("shading");
        off.load(&ctx, arc(vol.clone()), &tf, &tree.bricks, &layout)
            .expect("upload");
        off.draw(&ctx, &geo, cam.view_projection(), [0.0; 3])
            .expect("draw");
        off.read_image(&ctx).expect("readback")
    };
    let a = gpu(&v, normal_from_affine(&v.world_from_voxel()));
    let b = gpu(&m, normal_from_affine(&m.world_from_voxel()));
    let wrong = gpu(
        &m,
        sparsevol::core::shade::normal_matrix_for_spacing(m.spacing()),
    );
    off.destroy(&ctx);
    let opts = RenderOptions {
        mode: Mode::Standard,
        step: 0.2,
        min_transparency: 0.0,
        background: [0.0; 3],
        shade: Some(shading),
        ..RenderOptions::default()
    };
    let ray = |vol: &Volume| {
        Scene::new(vol, &tf, cam, w, h)
            .render(&opts, None)
            .expect("reference")
            .image
            .to_rgba8()
    };
    let (ra, rb) = (ray(&v), ray(&m));
    let (p, pr, pw) = (
        psnr(&a, &b).unwrap(),
        psnr(&ra, &rb).unwrap(),
        psnr(&a, &wrong).unwrap(),
    );
    let pg = psnr(&b, &rb).unwrap();
    eprintln!(
        "shaded mirror: GPU {p:.1} dB, ray caster {pr:.1} dB, GPU vs reference {pg:.1} dB; \
         spacing-only normals {pw:.1} dB"
    );
    assert!(p >= MIRROR_DB, "GPU: shaded mirror at {p:.1} dB");
    assert!(pr >= MIRROR_DB, "ray caster: shaded mirror at {pr:.1} dB");
    assert!(pg >= 40.0, "shaded mirror, GPU vs reference {pg:.1} dB");
    assert!(
        pw < p - 10.0,
        "the normal matrix made no difference ({pw:.1} dB)"
    );
    finish(ctx);
}
