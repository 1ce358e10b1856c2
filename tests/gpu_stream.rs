//! Drawing while streaming: 50 colormap changes, each issued before the previous one's
//! uploads finished, with frames drawn in between from the bricks the renderer reports
//! drawable. Afterwards every brick's atlas region is byte-exact, the frame equals a
//! fresh render of the same layout, and validation stayed silent. Orbiting uploads
//! nothing. Staging chunks are sized to the upload and released when it finished.

mod gpu_common;

use gpu_common::*;
use sparsevol::core::bricking::{BrickingOptions, Method, prepare};
use sparsevol::core::frame::{FrameScene, Slicing, slice_frame};
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::{Camera, Orbit, PackOptions};
use sparsevol::gpu::{Offscreen, OffscreenDesc, StreamDesc};

const W: u32 = 72;
const H: u32 = 64;

#[test]
fn fifty_colormap_changes_while_streaming_end_byte_exact() {
    let ctx = context();
    let volume = smooth_u8([48, 44, 40]);
    let pyramid = Pyramid::build(
        &volume,
        PyramidOptions {
            min_extent: 4,
            ..Default::default()
        },
        &|_, _| {},
    )
    .expect("pyramid");
    // Octree leaves lie on a fixed grid, so consecutive bands share many bricks and
    // repack keeps them in place; the rest is new.
    let opts = BrickingOptions {
        method: Method::Octree,
        octree: sparsevol::core::octree::OctreeOptions {
            leaf_size: 8,
            merge_ratio: 1.0,
        },
        ..Default::default()
    };
    let volume = arc(volume);
    let pack = PackOptions {
        texel_bytes: 1,
        ..Default::default()
    };
    let mut desc = OffscreenDesc::new(W, H);
    // Small chunks: one change needs several steps, so changes overlap.
    desc.stream = StreamDesc {
        chunk_bytes: 64 << 10,
        chunk_count: 2,
        parallel_gather: true,
    };
    let mut off = Offscreen::with_desc(&ctx, &desc).expect("offscreen");
    let cam = Camera::orbit(volume.world_bounds(), Orbit::default(), W as f32 / H as f32);
    let (mut kept, mut partial_frames, mut last) = (0, 0, None);
    for k in 0..50 {
        let lo = 40.0 + (k % 10) as f32 * 6.0;
        let tf = band_tf(lo, lo + 90.0 + (k % 7) as f32 * 5.0);
        let p = prepare(&volume, &pyramid, &tf, &opts).expect("bricks");
        let r = off.renderer_mut();
        let change = r
            .set_bricks(&ctx, volume.clone(), &p.tree.bricks, pack)
            .expect("set bricks");
        kept += change.bricks_kept;
        r.set_colormap(&ctx, &tf, tf.unit_distance(volume.spacing()))
            .expect("colormap");
        // One staging chunk, then a frame of what is complete, then the next change.
        off.upload_step(&ctx).expect("upload step");
        off.renderer_mut().poll(&ctx).expect("poll");
        let r = off.renderer();
        let drawable = r.drawable().to_vec();
        if drawable.iter().any(|d| !d) {
            partial_frames += 1;
        }
        let layout = r.layout().clone();
        let scene = FrameScene {
            drawable: Some(&drawable),
            ..scene(&volume, &p.tree, &layout)
        };
        let geo = slice_frame(&scene, &cam, Slicing::Count(48));
        off.draw_now(&ctx, &geo, cam.view_projection(), [0.0; 3])
            .expect("frame while streaming");
        assert_clean(&ctx);
        last = Some((tf, p));
    }
    eprintln!("{partial_frames} frames drew a partial set; {kept} bricks kept in place");
    assert!(
        partial_frames > 10,
        "changes never overlapped: {partial_frames}"
    );
    assert!(kept > 0, "repack never kept a brick in place");
    let (tf, p) = last.expect("50 changes");
    off.upload(&ctx).expect("finish uploads");
    assert!(off.renderer().drawable().iter().all(|d| *d));
    let layout = off.renderer().layout().clone();
    assert_atlas_holds_bricks(&ctx, &mut off, &volume, &p.tree.bricks, &layout);
    let geo = slice_frame(&scene(&volume, &p.tree, &layout), &cam, Slicing::Count(48));
    assert!(geo.polygons > 0);
    off.draw(&ctx, &geo, cam.view_projection(), [0.0; 3])
        .expect("final frame");
    let got = off.read_image(&ctx).expect("readback");
    off.destroy(&ctx);

    let mut fresh = Offscreen::with_desc(&ctx, &desc).expect("fresh offscreen");
    fresh
        .load(&ctx, volume.clone(), &tf, &p.tree.bricks, &layout)
        .expect("fresh upload");
    fresh
        .draw(&ctx, &geo, cam.view_projection(), [0.0; 3])
        .expect("fresh frame");
    let want = fresh.read_image(&ctx).expect("fresh readback");
    fresh.destroy(&ctx);
    assert!(want.pixels().any(|px| px.0[0] > 10), "the frame is empty");
    assert!(got == want, "streamed and fresh frames differ");
    finish(ctx);
}

#[test]
fn orbiting_uploads_nothing() {
    let ctx = context();
    let volume = smooth_u8([33, 31, 29]);
    let (tree, layout) = full_bricks(&volume, 12, 4096);
    let volume = arc(volume);
    let mut off = Offscreen::new(&ctx, 32, 32).expect("offscreen");
    off.load(&ctx, volume.clone(), &ramp_tf(), &tree.bricks, &layout)
        .expect("upload");
    let s = scene(&volume, &tree, &layout);
    let mut spacings = Vec::new();
    for f in 0..6 {
        let o = Orbit {
            azimuth_deg: 30.0 + 17.0 * f as f32,
            elevation_deg: 10.0 * f as f32,
            distance: 1.6,
        };
        let cam = Camera::orbit(s.bounds, o, 1.0);
        let geo = slice_frame(&s, &cam, Slicing::Count(40));
        spacings.push(geo.spacing);
        let fr = off
            .draw(&ctx, &geo, cam.view_projection(), [0.0; 3])
            .expect("frame");
        assert_eq!(fr.upload_bytes, 0, "frame {f} uploaded");
        assert!(!off.renderer().has_pending_uploads());
    }
    // The slice spacing changed with the view direction, and still nothing moved.
    assert!(spacings.windows(2).any(|w| w[0] != w[1]), "{spacings:?}");
    off.destroy(&ctx);
    finish(ctx);
}

#[test]
fn atlases_replaced_in_flight_are_released_after_the_timeline_passes() {
    let ctx = context();
    let volume = smooth_u8([40, 36, 32]);
    let (small, _) = full_bricks(&volume, 6, 4096);
    let (big, _) = full_bricks(&volume, 4096, 4096);
    let volume = arc(volume);
    let mut desc = OffscreenDesc::new(16, 16);
    desc.stream = StreamDesc {
        chunk_bytes: 64 << 10,
        chunk_count: 3,
        parallel_gather: false,
    };
    let mut off = Offscreen::with_desc(&ctx, &desc).expect("offscreen");
    let pack = PackOptions {
        texel_bytes: 1,
        ..Default::default()
    };
    let tf = ramp_tf();
    let d0 = tf.unit_distance(volume.spacing());
    let r = off.renderer_mut();
    r.set_bricks(&ctx, volume.clone(), &small.bricks, pack)
        .expect("first set");
    r.set_colormap(&ctx, &tf, d0).expect("colormap");
    // Copies into the first atlases are submitted and not waited for ...
    off.upload_step(&ctx).expect("step");
    off.upload_step(&ctx).expect("step");
    // ... when a brick set with other atlas extents replaces them.
    let change = off
        .renderer_mut()
        .set_bricks(&ctx, volume.clone(), &big.bricks, pack)
        .expect("second set");
    assert!(change.atlases_recreated, "{change:?}");
    assert!(
        off.renderer().parked() > 0,
        "the old atlases were not parked"
    );
    off.upload(&ctx).expect("finish");
    // The timeline passed every submission that used them: destroyed now.
    assert_eq!(off.renderer().parked(), 0);
    let layout = off.renderer().layout().clone();
    assert_atlas_holds_bricks(&ctx, &mut off, &volume, &big.bricks, &layout);
    off.destroy(&ctx);
    finish(ctx);
}

#[test]
fn staging_is_sized_to_the_upload_and_released_when_it_finishes() {
    let ctx = context();
    // A small set under the default knobs (3 x 8 MiB): one chunk of the smallest size
    // that holds it, not the whole ring.
    let small = smooth_u8([33, 31, 29]);
    let (tree, layout) = full_bricks(&small, 12, 4096);
    let small = arc(small);
    let mut off = Offscreen::new(&ctx, 16, 16).expect("offscreen");
    assert_eq!(
        off.renderer().staging_bytes(),
        0,
        "staging before any upload"
    );
    let (_, up) = off
        .load(&ctx, small.clone(), &ramp_tf(), &tree.bricks, &layout)
        .expect("upload");
    assert!(up.bytes < 64 << 10, "{} bytes", up.bytes);
    assert_eq!(up.staging_peak_bytes, 64 << 10, "{up:?}");
    assert_eq!(
        off.renderer().staging_bytes(),
        0,
        "staging kept after the set"
    );
    off.destroy(&ctx);

    // A set larger than the ring: `chunk_count` chunks of `chunk_bytes` at most.
    let big = smooth_u8([64, 64, 48]);
    let (tree, layout) = full_bricks(&big, 24, 4096);
    let big = arc(big);
    let mut desc = OffscreenDesc::new(16, 16);
    desc.stream = StreamDesc {
        chunk_bytes: 64 << 10,
        chunk_count: 2,
        parallel_gather: false,
    };
    let mut off = Offscreen::with_desc(&ctx, &desc).expect("offscreen");
    let (_, up) = off
        .load(&ctx, big.clone(), &ramp_tf(), &tree.bricks, &layout)
        .expect("upload");
    assert!(up.bytes > 128 << 10 && up.chunks > 2, "{up:?}");
    assert!(
        up.staging_peak_bytes >= 64 << 10 && up.staging_peak_bytes <= 128 << 10,
        "{up:?}"
    );
    assert_eq!(
        off.renderer().staging_bytes(),
        0,
        "staging kept after the set"
    );
    // The atlas is still exact after chunks were made and released.
    assert_atlas_holds_bricks(&ctx, &mut off, &big, &tree.bricks, &layout);
    off.destroy(&ctx);
    finish(ctx);
}
