//! Upload round trip on lavapipe: every brick's atlas region, copied back, holds the
//! volume's samples byte for byte — across several atlases, chunked staging and bricks
//! split into z slabs. A colormap change uploads only the colormap.

mod gpu_common;

use gpu_common::*;
use sparsevol::gpu::{Offscreen, OffscreenDesc};

fn check_round_trip(
    ctx: &sparsevol::gpu::Context,
    volume: sparsevol::core::Volume,
    max_samples: u32,
    atlas_max: u32,
    staging: u64,
) -> (usize, usize, u32) {
    let (tree, layout) = full_bricks(&volume, max_samples, atlas_max);
    let volume = arc(volume);
    let mut desc = OffscreenDesc::new(8, 8);
    desc.stream.chunk_bytes = staging;
    let mut off = Offscreen::with_desc(ctx, &desc).expect("offscreen");
    let (change, report) = off
        .load(ctx, volume.clone(), &ramp_tf(), &tree.bricks, &layout)
        .expect("upload");
    assert_eq!(change.bricks_queued, tree.bricks.len());
    let tb = volume.voxel_type().texel_size();
    let brick_bytes: u64 = tree
        .bricks
        .iter()
        .map(|b| {
            b.cells
                .sample_size()
                .iter()
                .map(|&n| n as u64)
                .product::<u64>()
                * tb as u64
        })
        .sum();
    assert!(report.bytes >= brick_bytes, "{report:?} < {brick_bytes}");
    eprintln!(
        "{} bricks, {} atlases, {} bytes, {} regions, {} chunks, GPU {:.2} ms ({:.0} MB/s), wall {:.2} ms ({:.0} MB/s)",
        tree.bricks.len(),
        layout.atlases.len(),
        report.bytes,
        report.regions,
        report.chunks,
        report.gpu_ms,
        report.gpu_mb_per_s(),
        report.wall_ms,
        report.wall_mb_per_s()
    );
    let atlases: Vec<Vec<u8>> = (0..layout.atlases.len())
        .map(|i| off.read_atlas(ctx, i).expect("atlas readback"))
        .collect();
    for (b, p) in tree.bricks.iter().zip(&layout.placements) {
        let s = b.cells.sample_size().map(|n| n as usize);
        let lo = b.cells.lo.map(|n| n as usize);
        let mut want = vec![0u8; s[0] * s[1] * s[2] * tb];
        volume.write_texels(lo, s, &mut want);
        let e = layout.atlases[p.atlas as usize].map(|n| n as usize);
        let atlas = &atlases[p.atlas as usize];
        let o = p.offset.map(|n| n as usize);
        for z in 0..s[2] {
            for y in 0..s[1] {
                let src = ((o[2] + z) * e[1] * e[0] + (o[1] + y) * e[0] + o[0]) * tb;
                let row = s[0] * tb;
                let w = (z * s[1] + y) * row;
                assert_eq!(
                    &atlas[src..src + row],
                    &want[w..w + row],
                    "brick {:?} row y={y} z={z}",
                    b.cells
                );
            }
        }
    }
    let n = tree.bricks.len();
    off.destroy(ctx);
    (n, layout.atlases.len(), report.chunks)
}

#[test]
fn upload_round_trip_many_bricks_several_atlases() {
    let ctx = context();
    // 9-sample bricks packed into atlases of at most 20 texels per side: several atlases;
    // 64 KiB staging: several chunks.
    let (bricks, atlases, chunks) =
        check_round_trip(&ctx, hashed_u16([33, 30, 27]), 9, 20, 64 << 10);
    assert!(
        bricks > 20 && atlases > 1 && chunks > 1,
        "{bricks} {atlases} {chunks}"
    );
    assert_clean(&ctx);
    finish(ctx);
}

#[test]
fn upload_round_trip_brick_larger_than_staging() {
    let ctx = context();
    // One brick of 64x60x40 u16 samples (300 KiB) through a 64 KiB staging buffer.
    let (bricks, _, chunks) =
        check_round_trip(&ctx, hashed_u16([64, 60, 40]), 4096, 4096, 64 << 10);
    assert_eq!(bricks, 1);
    assert!(chunks >= 5, "{chunks}");
    // u8 data as well.
    check_round_trip(&ctx, smooth_u8([40, 33, 20]), 17, 4096, 1 << 20);
    finish(ctx);
}

#[test]
fn colormap_change_uploads_only_the_colormap() {
    let ctx = context();
    let volume = smooth_u8([33, 33, 33]);
    let (tree, layout) = full_bricks(&volume, 17, 4096);
    let volume = arc(volume);
    let mut off = Offscreen::new(&ctx, 8, 8).expect("offscreen");
    off.load(&ctx, volume.clone(), &ramp_tf(), &tree.bricks, &layout)
        .expect("upload");
    // Same bricks, same layout: nothing but the colormap (256 RGBA entries) moves.
    let (change, report) = off
        .load(&ctx, volume, &transparent_tf(), &tree.bricks, &layout)
        .expect("re-upload");
    assert_eq!(change.bricks_queued, 0);
    assert_eq!(change.bricks_kept, tree.bricks.len());
    assert!(!change.atlases_recreated);
    assert_eq!(report.regions, 1, "{report:?}");
    assert!(report.bytes <= 256 * 16, "{report:?}");
    off.destroy(&ctx);
    finish(ctx);
}

#[test]
fn layout_change_uploads_only_new_bricks() {
    use sparsevol::core::pack::{PackOptions, repack};
    let ctx = context();
    let volume = hashed_u16([33, 33, 25]);
    let (tree, layout) = full_bricks(&volume, 9, 4096);
    let volume = arc(volume);
    let mut off = Offscreen::new(&ctx, 8, 8).expect("offscreen");
    off.load(&ctx, volume.clone(), &ramp_tf(), &tree.bricks, &layout)
        .expect("upload");
    // A "colormap change" that drops every third brick; repack keeps the survivors
    // where they were, so nothing but the colormap should move.
    let kept: Vec<_> = tree
        .bricks
        .iter()
        .enumerate()
        .filter(|(i, _)| i % 3 != 0)
        .map(|(_, b)| *b)
        .collect();
    let opts = PackOptions {
        texel_bytes: 2,
        ..Default::default()
    };
    let re = repack(&tree.bricks, &layout, &kept, opts, 0.0).expect("repack");
    let (change, report) = off
        .load(&ctx, volume.clone(), &ramp_tf(), &kept, &re.layout)
        .expect("re-upload");
    if re.incremental {
        assert!(!change.atlases_recreated);
        assert_eq!(change.bricks_queued, re.upload.len());
        assert_eq!(change.bricks_kept, kept.len() - re.upload.len());
        // Only the colormap region moves when no brick is new.
        assert_eq!(report.regions as usize, 1 + re.upload.len(), "{report:?}");
    } else {
        assert_eq!(change.bricks_queued, kept.len());
    }
    // Every brick of the new layout reads back right.
    for (b, p) in kept.iter().zip(&re.layout.placements) {
        let atlas = off.read_atlas(&ctx, p.atlas as usize).expect("readback");
        let e = re.layout.atlases[p.atlas as usize].map(|n| n as usize);
        let s = b.cells.sample_size().map(|n| n as usize);
        let mut want = vec![0u8; s[0] * s[1] * s[2] * 2];
        volume.write_texels(b.cells.lo.map(|n| n as usize), s, &mut want);
        let o = p.offset.map(|n| n as usize);
        for z in 0..s[2] {
            for y in 0..s[1] {
                let src = ((o[2] + z) * e[1] * e[0] + (o[1] + y) * e[0] + o[0]) * 2;
                let w = (z * s[1] + y) * s[0] * 2;
                assert_eq!(&atlas[src..src + s[0] * 2], &want[w..w + s[0] * 2]);
            }
        }
    }
    off.destroy(&ctx);
    finish(ctx);
}
