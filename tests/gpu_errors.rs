//! Error paths, each forced: the renderer fails to create after its pipeline exists, a
//! staging chunk is too small for a brick, atlas memory runs out while the old atlases
//! are bound. Each returns a clear error, leaves the previous state drawable, and tears
//! down validation-clean (no leaked object or allocation).

mod gpu_common;

use gpu_common::*;
use sparsevol::core::Orbit;
use sparsevol::gpu::{Error, Offscreen, OffscreenDesc, Renderer, RendererDesc, StreamDesc};

#[test]
fn renderer_creation_failures_leak_nothing() {
    let ctx = context();
    let mut desc = RendererDesc::dynamic(sparsevol::ash::vk::Format::R8G8B8A8_UNORM);
    // The uploader fails after the pipeline exists: no chunks at all.
    desc.stream.chunk_count = 0;
    let err = Renderer::new(&ctx, &desc)
        .err()
        .expect("zero chunks refused");
    assert!(err.to_string().contains("chunk count"), "{err}");
    // An impossible staging budget: refused against the device's allocation limit
    // (chunks are allocated lazily, so this is the only place it can fail early).
    desc.stream = StreamDesc {
        chunk_bytes: 1 << 50,
        chunk_count: 2,
        parallel_gather: true,
    };
    let err = Renderer::new(&ctx, &desc)
        .err()
        .expect("a 1 PiB chunk was accepted");
    assert!(err.to_string().contains("staging chunk"), "{err}");
    finish(ctx);
}

#[test]
fn refused_brick_sets_keep_the_previous_one() {
    let ctx = context();
    let volume = smooth_u8([40, 36, 30]);
    let (tree, layout) = full_bricks(&volume, 12, 4096);
    let (big_tree, big_layout) = full_bricks(&volume, 4096, 4096);
    let volume = arc(volume);
    let mut desc = OffscreenDesc::new(48, 40);
    desc.stream.chunk_bytes = 64 << 10;
    let mut off = Offscreen::with_desc(&ctx, &desc).expect("offscreen");
    off.load(&ctx, volume.clone(), &ramp_tf(), &tree.bricks, &layout)
        .expect("upload");
    let (cam, geo) = view(&volume, &tree, &layout, Orbit::default(), 1.2, 40);
    off.draw(&ctx, &geo, cam.view_projection(), [0.0; 3])
        .expect("frame");
    let before = off.read_image(&ctx).expect("readback");

    // A brick whose one z-slice (300x300 u8) exceeds a 64 KiB chunk is refused before
    // anything changes.
    let huge = sparsevol::core::Volume::new(
        [300, 300, 2],
        [1.0; 3],
        sparsevol::core::VoxelData::U8(vec![7; 300 * 300 * 2]),
    )
    .expect("volume");
    let (huge_tree, huge_layout) = full_bricks(&huge, 4096, 4096);
    let err = off
        .renderer_mut()
        .set_volume(&ctx, arc(huge), &huge_tree.bricks, &huge_layout)
        .expect_err("a 90000-byte slice in a 64 KiB chunk");
    assert!(err.to_string().contains("staging chunk"), "{err}");

    // The second atlas of the new set is too large for the device (8 GiB) after the
    // first one was made: the new images are freed, the old ones stay bound.
    let mut oom = big_layout.clone();
    let max3d = ctx.properties().limits.max_image_dimension3_d;
    oom.atlases.push([max3d, max3d, max3d.min(512)]);
    let err = off
        .renderer_mut()
        .set_volume(&ctx, volume.clone(), &big_tree.bricks, &oom)
        .expect_err("an 8 GiB atlas");
    assert!(
        matches!(&err, Error::Unsupported(m) if m.contains("atlas 1") && m.contains("maxResourceSize")),
        "{err}"
    );
    assert_eq!(
        off.renderer().layout(),
        &layout,
        "the old table was replaced"
    );
    off.draw(&ctx, &geo, cam.view_projection(), [0.0; 3])
        .expect("frame after the failures");
    let after = off.read_image(&ctx).expect("readback");
    assert!(before == after, "the failures changed the picture");
    off.destroy(&ctx);
    finish(ctx);
}
