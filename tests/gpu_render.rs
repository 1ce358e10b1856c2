//! Rendering on lavapipe: a transparent colormap leaves the background exact; one brick
//! and many small bricks give the same image (no seams); the camera's up is the PNG's
//! top; clear errors for a missing device and bad sizes.

mod gpu_common;

use gpu_common::*;
use sparsevol::core::Orbit;
use sparsevol::gpu::{
    Context, ContextDesc, Error, Offscreen, OffscreenDesc, TargetFormat, Validation,
};
use sparsevol::headless::{StillDesc, render_to_image};

const W: u32 = 128;
const H: u32 = 112;

fn orbit() -> Orbit {
    Orbit {
        azimuth_deg: 35.0,
        elevation_deg: 25.0,
        distance: 1.4,
    }
}

#[test]
fn transparent_colormap_gives_the_background_exactly() {
    let ctx = context();
    let volume = smooth_u8([33, 33, 33]);
    let (tree, layout) = full_bricks(&volume, 17, 4096);
    let (cam, geo) = view(&volume, &tree, &layout, orbit(), W as f32 / H as f32, 64);
    assert!(geo.polygons > 0);
    let bg = [0.2, 0.4, 0.6];
    let (img, _) = render_to_image(
        &ctx,
        &StillDesc {
            volume: &arc(volume),
            tf: &transparent_tf(),
            bricks: &tree.bricks,
            layout: &layout,
            geometry: &geo,
            view_proj: cam.view_projection(),
            width: W,
            height: H,
            background: bg,
            blend: Default::default(),
            shading: None,
        },
    )
    .expect("render");
    let want = [51u8, 102, 153, 255];
    for (x, y, p) in img.enumerate_pixels() {
        assert_eq!(p.0, want, "pixel {x},{y}");
    }
    finish(ctx);
}

#[test]
fn one_brick_and_many_bricks_agree_within_2_of_255() {
    let ctx = context();
    let volume = arc(smooth_u8([41, 37, 33]));
    let aspect = W as f32 / H as f32;
    let mut off = Offscreen::new(&ctx, W, H).expect("offscreen");
    let mut images = Vec::new();
    for (max_samples, atlas_max) in [(4096, 4096), (9, 4096), (9, 24)] {
        let (tree, layout) = full_bricks(&volume, max_samples, atlas_max);
        let (cam, geo) = view(&volume, &tree, &layout, orbit(), aspect, 96);
        off.load(&ctx, volume.clone(), &ramp_tf(), &tree.bricks, &layout)
            .expect("upload");
        let frame = off
            .draw(&ctx, &geo, cam.view_projection(), [0.0; 3])
            .expect("draw");
        let img = off.read_image(&ctx).expect("readback");
        eprintln!(
            "{} bricks in {} atlases, {} polygons, {} draws: draw {:.2} ms GPU, {:.2} ms wall",
            tree.bricks.len(),
            layout.atlases.len(),
            geo.polygons,
            geo.draws.len(),
            frame.draw_gpu_ms,
            frame.wall_ms
        );
        images.push(img);
    }
    let lit = images[0].pixels().filter(|p| p.0[0] > 20).count();
    assert!(
        lit > (W * H / 10) as usize,
        "the reference image is nearly empty ({lit} lit pixels)"
    );
    for other in &images[1..] {
        let mut worst = 0;
        for (a, b) in images[0].pixels().zip(other.pixels()) {
            for c in 0..4 {
                worst = worst.max((a.0[c] as i32 - b.0[c] as i32).abs());
            }
        }
        let hist = (0..=worst).map(|d| {
            images[0]
                .pixels()
                .zip(other.pixels())
                .filter(|(a, b)| {
                    (0..4).map(|c| (a.0[c] as i32 - b.0[c] as i32).abs()).max() == Some(d)
                })
                .count()
        });
        eprintln!(
            "max channel difference: {worst}/255; pixels per difference: {:?}",
            hist.collect::<Vec<_>>()
        );
        assert!(worst <= 2, "max channel difference {worst}/255");
    }
    off.destroy(&ctx);
    finish(ctx);
}

#[test]
fn camera_up_is_the_top_row() {
    // A volume bright only in its upper half (+y): the upper image half is brighter.
    let ctx = context();
    let n = [33, 33, 33];
    let mut v = Vec::new();
    for _k in 0..n[2] {
        for j in 0..n[1] {
            for _i in 0..n[0] {
                v.push(if j > 20 { 250u8 } else { 0 });
            }
        }
    }
    let volume = sparsevol::core::Volume::new(n, [1.0; 3], sparsevol::core::VoxelData::U8(v))
        .expect("volume");
    let (tree, layout) = full_bricks(&volume, 4096, 4096);
    let o = Orbit {
        azimuth_deg: 0.0,
        elevation_deg: 0.0,
        distance: 1.5,
    };
    let (cam, geo) = view(&volume, &tree, &layout, o, 1.0, 64);
    let (img, _) = render_to_image(
        &ctx,
        &StillDesc {
            volume: &arc(volume),
            tf: &ramp_tf(),
            bricks: &tree.bricks,
            layout: &layout,
            geometry: &geo,
            view_proj: cam.view_projection(),
            width: 64,
            height: 64,
            background: [0.0; 3],
            blend: Default::default(),
            shading: None,
        },
    )
    .expect("render");
    let sum = |rows: std::ops::Range<u32>| -> u64 {
        rows.flat_map(|y| (0..64).map(move |x| (x, y)))
            .map(|(x, y)| img.get_pixel(x, y).0[0] as u64)
            .sum()
    };
    let (top, bottom) = (sum(0..32), sum(32..64));
    assert!(top > 4 * bottom.max(1), "top {top}, bottom {bottom}");
    finish(ctx);
}

#[test]
fn missing_device_is_a_clear_error() {
    let desc = ContextDesc {
        app_name: "sparsevol tests".into(),
        device_filter: Some("no-such-gpu-xyz".into()),
        validation: Validation::Off,
    };
    match Context::new(&desc) {
        Err(Error::NoDevice(msg)) => {
            assert!(
                msg.contains("no-such-gpu-xyz") && msg.contains("available"),
                "{msg}"
            );
        }
        Err(e) => panic!("expected NoDevice, got {e}"),
        Ok(ctx) => {
            let name = ctx.device_name();
            // SAFETY: nothing was made with it.
            unsafe { ctx.destroy() };
            panic!("the filter matched device `{name}`");
        }
    }
}

#[test]
fn bad_sizes_and_layouts_are_clear_errors() {
    let ctx = context();
    for (w, h) in [(0, 10), (10, 0), (1 << 20, 4)] {
        match Offscreen::new(&ctx, w, h) {
            Err(Error::Invalid { field, .. }) => assert_eq!(field, "image size"),
            Err(e) => panic!("{w}x{h}: expected Invalid, got {e}"),
            Ok(o) => {
                o.destroy(&ctx);
                panic!("{w}x{h} accepted");
            }
        }
    }
    let volume = smooth_u8([17, 17, 17]);
    let (tree, mut layout) = full_bricks(&volume, 4096, 4096);
    layout.atlases[0][0] -= 1;
    let mut off = Offscreen::new(&ctx, 8, 8).expect("offscreen");
    let err = off
        .load(&ctx, arc(volume), &ramp_tf(), &tree.bricks, &layout)
        .expect_err("brick outside its atlas");
    assert!(err.to_string().contains("does not fit"), "{err}");
    off.destroy(&ctx);
    finish(ctx);
}

/// The same slice compositing on the CPU, independent of bricks and polygons: per pixel,
/// the ray meets the global planes `n·x = n·target + iΔ` back to front; each hit inside
/// the volume is a trilinear sample, a colormap lookup, the opacity correction for Δ and
/// a premultiplied `over`.
fn cpu_slices(
    volume: &sparsevol::core::Volume,
    tf: &sparsevol::core::TransferFunction,
    cam: &sparsevol::core::Camera,
    delta: f32,
    (w, h): (u32, u32),
    bg: [f32; 3],
) -> image::RgbaImage {
    use sparsevol::core::transfer::correct_alpha;
    let n = cam.view_dir();
    let a = n.dot(cam.target);
    let (lo, hi) = volume.world_bounds();
    let s = volume.spacing();
    let d0 = tf.unit_distance(s);
    let corners = (0..8).map(|c| {
        glam::Vec3::new(
            if c & 1 == 0 { lo[0] } else { hi[0] },
            if c & 2 == 0 { lo[1] } else { hi[1] },
            if c & 4 == 0 { lo[2] } else { hi[2] },
        )
    });
    let (dmin, dmax) = corners.fold((f32::INFINITY, f32::NEG_INFINITY), |(x, y), c| {
        (x.min(n.dot(c)), y.max(n.dot(c)))
    });
    let i_lo = ((dmin - a) / delta)
        .ceil()
        .max(((n.dot(cam.eye) + cam.near - a) / delta).ceil()) as i64;
    let i_hi = ((dmax - a) / delta).ceil() as i64 - 1;
    image::RgbaImage::from_fn(w, h, |px, py| {
        let (o, d) = cam.ray(px as f32, py as f32, w, h);
        let mut c = bg;
        for i in (i_lo..=i_hi).rev() {
            let t = (a + i as f32 * delta - n.dot(o)) / n.dot(d);
            let x = o + t * d;
            let eps = 1e-4;
            if t <= 0.0 || (0..3).any(|k| x[k] < lo[k] - eps || x[k] > hi[k] + eps) {
                continue;
            }
            let v = volume.trilinear([x.x / s[0], x.y / s[1], x.z / s[2]]);
            let rgba = tf.lookup(v);
            let alpha = correct_alpha(rgba[3], delta / d0);
            for k in 0..3 {
                c[k] = rgba[k] * alpha + (1.0 - alpha) * c[k];
            }
        }
        image::Rgba([
            (c[0].clamp(0.0, 1.0) * 255.0).round() as u8,
            (c[1].clamp(0.0, 1.0) * 255.0).round() as u8,
            (c[2].clamp(0.0, 1.0) * 255.0).round() as u8,
            255,
        ])
    })
}

fn psnr(a: &image::RgbaImage, b: &image::RgbaImage) -> f64 {
    let mut se = 0.0;
    let mut n = 0.0;
    for (p, q) in a.pixels().zip(b.pixels()) {
        for k in 0..3 {
            se += (p.0[k] as f64 - q.0[k] as f64).powi(2);
            n += 1.0;
        }
    }
    let mse = se / n;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

#[test]
fn gpu_matches_cpu_slice_compositing_psnr_40db() {
    let ctx = context();
    let volume = smooth_u8([41, 37, 33]);
    let tf = ramp_tf();
    let aspect = W as f32 / H as f32;
    let (tree, layout) = full_bricks(&volume, 9, 4096);
    let bg = [0.05, 0.05, 0.1];
    for slices in [64, 400] {
        let (cam, geo) = view(&volume, &tree, &layout, orbit(), aspect, slices);
        let cpu = cpu_slices(&volume, &tf, &cam, geo.spacing, (W, H), bg);
        for format in [
            TargetFormat::Rgba32F,
            TargetFormat::Rgba16F,
            TargetFormat::Rgba8,
        ] {
            let mut desc = OffscreenDesc::new(W, H);
            desc.format = format;
            let mut off = Offscreen::with_desc(&ctx, &desc).expect("offscreen");
            let vol = arc(volume.clone());
            off.load(&ctx, vol, &tf, &tree.bricks, &layout)
                .expect("upload");
            off.draw(&ctx, &geo, cam.view_projection(), bg)
                .expect("draw");
            let gpu = off.read_image(&ctx).expect("readback");
            off.destroy(&ctx);
            let p = psnr(&gpu, &cpu);
            eprintln!("{slices} slices, {format:?}: PSNR GPU vs CPU {p:.1} dB");
            if format == TargetFormat::Rgba32F {
                assert!(p >= 40.0, "{slices} slices: PSNR {p:.1} dB < 40 dB");
            }
        }
    }
    finish(ctx);
}

/// Sparse blobs: a few Gaussian spots of different sizes on a dark, faintly noisy floor.
fn blobs_u8(n: [usize; 3]) -> sparsevol::core::Volume {
    let spots = [
        ([0.3, 0.35, 0.4], 0.10, 230.0),
        ([0.7, 0.6, 0.55], 0.07, 200.0),
        ([0.45, 0.75, 0.25], 0.05, 250.0),
    ];
    let mut v = Vec::with_capacity(n[0] * n[1] * n[2]);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let p = [i, j, k];
                let mut f = ((i * 7 + j * 13 + k * 29) % 11) as f32;
                for (c, r, amp) in spots {
                    let d2: f32 = (0..3)
                        .map(|a| (p[a] as f32 / (n[a] - 1) as f32 - c[a]).powi(2))
                        .sum();
                    f += amp * (-d2 / (r * r)).exp();
                }
                v.push(f.round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    sparsevol::core::Volume::new(n, [1.0, 1.0, 1.25], sparsevol::core::VoxelData::U8(v))
        .expect("volume")
}

#[test]
fn full_octree_and_amr_render_alike_psnr_45db() {
    use sparsevol::core::bricking::{BrickingOptions, Method, prepare};
    use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
    let ctx = context();
    let volume = blobs_u8([64, 56, 48]);
    let tf = ramp_tf();
    let pyramid = Pyramid::build(&volume, PyramidOptions::default(), &|_, _| {}).expect("pyramid");
    let volume = arc(volume);
    let aspect = W as f32 / H as f32;
    let mut off = Offscreen::new(&ctx, W, H).expect("offscreen");
    let mut images = Vec::new();
    for method in [Method::Full, Method::Octree, Method::Amr] {
        let mut opts = BrickingOptions {
            method,
            ..Default::default()
        };
        opts.octree.leaf_size = 8;
        opts.pack.texel_bytes = 1;
        let prepared = prepare(&volume, &pyramid, &tf, &opts).expect("bricking");
        let (cam, geo) = view(
            &volume,
            &prepared.tree,
            &prepared.layout,
            orbit(),
            aspect,
            128,
        );
        let (_, up) = off
            .load(
                &ctx,
                volume.clone(),
                &tf,
                &prepared.tree.bricks,
                &prepared.layout,
            )
            .expect("upload");
        off.draw(&ctx, &geo, cam.view_projection(), [0.0; 3])
            .expect("draw");
        images.push(off.read_image(&ctx).expect("readback"));
        eprintln!(
            "{method}: {} bricks, atlas bytes {}, uploaded {} bytes, {} polygons",
            prepared.tree.bricks.len(),
            prepared.layout.bytes(),
            up.bytes,
            geo.polygons
        );
    }
    off.destroy(&ctx);
    let lit = images[0].pixels().filter(|p| p.0[0] > 20).count();
    assert!(
        lit > 200,
        "the full image is nearly empty ({lit} lit pixels)"
    );
    for (name, img) in ["octree", "amr"].iter().zip(&images[1..]) {
        let p = psnr(&images[0], img);
        eprintln!("full vs {name}: PSNR {p:.1} dB");
        assert!(p >= 45.0, "full vs {name}: PSNR {p:.1} dB < 45 dB");
    }
    finish(ctx);
}

#[test]
fn nearest_colormap_lookup_is_a_sampler_choice() {
    use sparsevol::core::{Interpolation, TransferFunction, Volume, VoxelData};
    // Every sample is 100: table position 100/255·3 ≈ 1.18 between entry 1 (red) and
    // entry 2 (blue). Nearest gives pure red; linear mixes in 18 % blue.
    let ctx = context();
    let n = [17, 17, 17];
    let volume = Volume::new(n, [1.0; 3], VoxelData::U8(vec![100; 17 * 17 * 17])).expect("volume");
    let table = vec![
        [0.0, 0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0, 0.2],
        [0.0, 0.0, 1.0, 0.2],
        [0.0, 1.0, 0.0, 0.2],
    ];
    let (tree, layout) = full_bricks(&volume, 4096, 4096);
    let (cam, geo) = view(&volume, &tree, &layout, orbit(), 1.0, 48);
    let volume = arc(volume);
    let mut off = Offscreen::new(&ctx, 64, 64).expect("offscreen");
    let mut centre = Vec::new();
    for interpolation in [Interpolation::Nearest, Interpolation::Linear] {
        let tf = TransferFunction::from_table((0.0, 255.0), table.clone(), interpolation);
        off.load(&ctx, volume.clone(), &tf, &tree.bricks, &layout)
            .expect("upload");
        off.draw(&ctx, &geo, cam.view_projection(), [0.0; 3])
            .expect("draw");
        centre.push(off.read_image(&ctx).expect("readback").get_pixel(32, 32).0);
    }
    off.destroy(&ctx);
    let (nearest, linear) = (centre[0], centre[1]);
    assert!(nearest[0] > 100 && nearest[2] == 0, "nearest: {nearest:?}");
    assert!(
        linear[2] > 10 && linear[0] > linear[2],
        "linear: {linear:?}"
    );
    finish(ctx);
}
