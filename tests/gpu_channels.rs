//! A two-channel stack on the slicing path against the ray caster (issue 13 item 4),
//! on lavapipe with validation on: channel 0 a ball, channel 1 a box in another region,
//! AMR bricks from the union of both channels' relevance, one RG8 atlas, one colormap
//! row per channel, densities added (`core::channels`); ≥ 40 dB against the ray-cast
//! reference over the bricks' cells (the threshold of `gpu_blend.rs`), and each
//! channel's colour appears where its region is.

mod common;
mod gpu_common;

use common::two_regions;
use gpu_common::*;
use sparsevol::core::bricking::{BrickingOptions, Method, Prepared};
use sparsevol::core::channels::{self, ChannelStyle, Channels};
use sparsevol::core::metrics::psnr;
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::raycast::render::REFERENCE_STEP;
use sparsevol::core::raycast::{Mode, Occupancy, RenderOptions, Scene};
use sparsevol::core::{Orbit, TransferFunction, Volume, VoxelData};
use sparsevol::gpu::Offscreen;

const W: u32 = 120;
const H: u32 = 80;

/// The AMR bricks of the union of the channels' relevance
/// (minimum extent 4), packed with `texel_bytes` per atlas texel.
fn union_bricks(stack: &Channels, tfs: &[TransferFunction], texel_bytes: u32) -> Prepared {
    let popts = PyramidOptions {
        min_extent: 4,
        ..Default::default()
    };
    let pyramids: Vec<Pyramid> = stack
        .volumes()
        .iter()
        .map(|x| Pyramid::build(x, popts, &|_, _| {}).expect("pyramid"))
        .collect();
    let mut opts = BrickingOptions {
        method: Method::Amr,
        ..Default::default()
    };
    opts.amr.min_extent = 4;
    opts.pack.texel_bytes = texel_bytes;
    channels::prepare(stack, &pyramids, tfs, &opts).expect("bricks")
}

#[test]
fn two_channels_match_the_ray_caster_on_union_bricks() {
    let ctx = context();
    let stack = two_regions();
    let v = stack.volumes();
    // Both colormaps over the common domain 0..255 (one value mapping on the GPU).
    let styles = [
        ChannelStyle {
            colormap: "magenta".into(),
            lo: 30.0,
            hi: 255.0,
            opacity: 0.3,
        },
        ChannelStyle {
            colormap: "green".into(),
            lo: 30.0,
            hi: 255.0,
            opacity: 0.2,
        },
    ];
    let tfs: Vec<TransferFunction> = styles
        .iter()
        .map(|s| channels::channel_colormap(s, (0.0, 255.0), 256).expect("colormap"))
        .collect();
    let p = union_bricks(&stack, &tfs, channels::atlas_components(2) as u32);
    assert!(!p.tree.bricks.is_empty());
    let orbit = Orbit {
        azimuth_deg: 20.0,
        elevation_deg: 15.0,
        distance: 1.4,
    };
    let (cam, geo) = view(&v[0], &p.tree, &p.layout, orbit, W as f32 / H as f32, 600);
    let bg = [0.0, 0.0, 0.0];
    let mut off = Offscreen::new(&ctx, W, H).expect("offscreen");
    let arcs = [arc(v[0].clone()), arc(v[1].clone())];
    off.load_channels(&ctx, &arcs, &[&tfs[0], &tfs[1]], &p.tree.bricks, &p.layout)
        .expect("upload");
    off.draw(&ctx, &geo, cam.view_projection(), bg)
        .expect("draw");
    let gpu = off.read_image(&ctx).expect("readback");
    off.destroy(&ctx);
    assert_clean(&ctx);
    let occ = Occupancy::from_bricks(&p.tree.bricks, v[0].cell_dims(), 1);
    let ropts = RenderOptions {
        mode: Mode::Standard,
        step: REFERENCE_STEP,
        min_transparency: 0.0,
        background: bg,
        ..RenderOptions::default()
    };
    let more = [(&v[1], &tfs[1])];
    let reference = Scene::new(&v[0], &tfs[0], cam, W, H)
        .with_channels(&more)
        .with_skip(&occ)
        .render(&ropts, None)
        .expect("reference")
        .image
        .to_rgba8();
    let db = psnr(&gpu, &reference).expect("same size");
    eprintln!(
        "2 channels: {} AMR bricks, GPU vs ray caster {db:.1} dB",
        p.tree.bricks.len()
    );
    assert!(db >= 40.0, "PSNR {db:.1} dB < 40 dB");
    // Both channels show: magenta pixels (red and blue, no green) and green ones.
    let magenta = gpu
        .pixels()
        .filter(|q| q.0[0] > 40 && q.0[2] > 40 && q.0[1] < 10)
        .count();
    let green = gpu
        .pixels()
        .filter(|q| q.0[1] > 40 && q.0[0] < 10 && q.0[2] < 10)
        .count();
    assert!(
        magenta > 100 && green > 100,
        "magenta {magenta}, green {green}"
    );
    finish(ctx);
}

/// Three u16 channels (an RGBA16 atlas with one padding component): the ball, the box
/// and a slab, each under its own colour, against the ray caster (≥ 40 dB).
#[test]
fn three_u16_channels_match_the_ray_caster() {
    let ctx = context();
    let two = two_regions();
    let d = two.first().dims();
    let widen = |v: &Volume| match v.data() {
        VoxelData::U8(x) => VoxelData::U16(x.iter().map(|&s| s as u16 * 200).collect()),
        _ => unreachable!("u8 channels"),
    };
    let mut slab = vec![0u16; d[0] * d[1] * d[2]];
    for k in 2..6 {
        for j in 0..d[1] {
            for i in 0..d[0] {
                slab[i + d[0] * (j + d[1] * k)] = 30000 + (j as u16) * 500;
            }
        }
    }
    let vols = vec![
        Volume::new(d, [1.0; 3], widen(&two.volumes()[0])).expect("0"),
        Volume::new(d, [1.0; 3], widen(&two.volumes()[1])).expect("1"),
        Volume::new(d, [1.0; 3], VoxelData::U16(slab)).expect("2"),
    ];
    let stack = Channels::new(vols).expect("stack");
    let v = stack.volumes();
    let tfs: Vec<TransferFunction> = ["red", "green", "blue"]
        .iter()
        .map(|c| {
            let s = ChannelStyle {
                colormap: c.to_string(),
                lo: 6000.0,
                hi: 51000.0,
                opacity: 0.25,
            };
            channels::channel_colormap(&s, (0.0, 51000.0), 1024).expect("colormap")
        })
        .collect();
    let p = union_bricks(&stack, &tfs, 2 * channels::atlas_components(3) as u32);
    let orbit = Orbit {
        azimuth_deg: 30.0,
        elevation_deg: 25.0,
        distance: 1.4,
    };
    let (cam, geo) = view(&v[0], &p.tree, &p.layout, orbit, W as f32 / H as f32, 600);
    let bg = [0.0, 0.0, 0.0];
    let mut off = Offscreen::new(&ctx, W, H).expect("offscreen");
    let arcs: Vec<_> = v.iter().map(|x| arc(x.clone())).collect();
    let refs: Vec<&TransferFunction> = tfs.iter().collect();
    off.load_channels(&ctx, &arcs, &refs, &p.tree.bricks, &p.layout)
        .expect("upload");
    off.draw(&ctx, &geo, cam.view_projection(), bg)
        .expect("draw");
    let gpu = off.read_image(&ctx).expect("readback");
    off.destroy(&ctx);
    assert_clean(&ctx);
    let occ = Occupancy::from_bricks(&p.tree.bricks, v[0].cell_dims(), 1);
    let ropts = RenderOptions {
        mode: Mode::Standard,
        step: REFERENCE_STEP,
        min_transparency: 0.0,
        background: bg,
        ..RenderOptions::default()
    };
    let more = [(&v[1], &tfs[1]), (&v[2], &tfs[2])];
    let reference = Scene::new(&v[0], &tfs[0], cam, W, H)
        .with_channels(&more)
        .with_skip(&occ)
        .render(&ropts, None)
        .expect("reference")
        .image
        .to_rgba8();
    let db = psnr(&gpu, &reference).expect("same size");
    eprintln!(
        "3 u16 channels: {} AMR bricks, GPU vs ray caster {db:.1} dB",
        p.tree.bricks.len()
    );
    assert!(db >= 40.0, "PSNR {db:.1} dB < 40 dB");
    for c in 0..3 {
        let lit = gpu.pixels().filter(|q| q.0[c] > 40).count();
        assert!(lit > 100, "channel {c}: {lit} pixels");
    }
    finish(ctx);
}
