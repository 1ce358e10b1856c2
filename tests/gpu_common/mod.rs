//! Shared helpers of the lavapipe tests: a validated context that fails loudly when no
//! device exists, small volumes, bricking and slicing shortcuts.
#![allow(dead_code)]

use std::sync::Arc;

use sparsevol::core::bricking::{BrickingOptions, Method};
use sparsevol::core::frame::{FrameScene, Slicing, slice_frame};
use sparsevol::core::pack::{PackOptions, pack};
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::{
    AtlasLayout, Brick, BrickTree, Camera, ControlPoint, Orbit, SliceGeometry, TransferFunction,
    Volume, VoxelData,
};
use sparsevol::gpu::{Context, ContextDesc, Validation};

/// A context on the test device (env `SPARSEVOL_TEST_DEVICE` filters by name) with the
/// validation layer required. No device is a test failure, never a skip.
pub fn context() -> Context {
    let desc = ContextDesc {
        app_name: "sparsevol tests".into(),
        device_filter: std::env::var("SPARSEVOL_TEST_DEVICE").ok(),
        validation: Validation::Required,
    };
    match Context::new(&desc) {
        Ok(ctx) => ctx,
        Err(e) => panic!(
            "GPU tests need a Vulkan 1.3 device and the validation layer \
             (Debian: apt-get install libvulkan1 mesa-vulkan-drivers vulkan-validationlayers): {e}"
        ),
    }
}

/// Fails when the validation layer said anything so far.
pub fn assert_clean(ctx: &Context) {
    let m = ctx.validation_log().messages();
    assert!(m.is_empty(), "validation messages:\n{}", m.join("\n"));
}

/// Destroys the context and fails on any validation message, leaks at device
/// destruction included.
pub fn finish(ctx: Context) {
    let log = ctx.validation_log();
    // SAFETY: the tests destroy what they made before finishing.
    unsafe { ctx.destroy() };
    let m = log.messages();
    assert!(m.is_empty(), "validation messages:\n{}", m.join("\n"));
}

/// A smooth u8 volume: a wide Gaussian blob plus a gentle ramp.
pub fn smooth_u8(n: [usize; 3]) -> Volume {
    let mut v = Vec::with_capacity(n[0] * n[1] * n[2]);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let p = [i, j, k].map(|x| x as f32);
                let c = [0, 1, 2].map(|a| (n[a] - 1) as f32 * 0.5);
                let r2: f32 = (0..3)
                    .map(|a| ((p[a] - c[a]) / (0.35 * n[a] as f32)).powi(2))
                    .sum();
                let f = 200.0 * (-r2).exp() + 40.0 * p[0] / n[0] as f32;
                v.push(f.round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    Volume::new(n, [1.0; 3], VoxelData::U8(v)).expect("valid test volume")
}

/// A u16 volume with distinct values everywhere (for byte-exact round trips).
pub fn hashed_u16(n: [usize; 3]) -> Volume {
    let v: Vec<u16> = (0..n[0] * n[1] * n[2])
        .map(|x| (x as u32).wrapping_mul(2654435761).rotate_left(7) as u16)
        .collect();
    Volume::new(n, [1.0, 1.5, 2.0], VoxelData::U16(v)).expect("valid test volume")
}

/// The pyramid of `volume` and AMR bricking options stopping at 4 cells (a level's
/// extent and a cut's), the small scale the GPU comparisons brick at.
pub fn amr_setup(volume: &Volume) -> (Pyramid, BrickingOptions) {
    let options = PyramidOptions {
        min_extent: 4,
        ..Default::default()
    };
    let pyramid = Pyramid::build(volume, options, &|_, _| {}).expect("pyramid");
    let mut opts = BrickingOptions {
        method: Method::Amr,
        ..Default::default()
    };
    opts.amr.min_extent = 4;
    (pyramid, opts)
}

/// A smooth colormap over 0..255: transparent below 30, then a warm ramp.
pub fn ramp_tf() -> TransferFunction {
    let p = |value, rgba| ControlPoint { value, rgba };
    TransferFunction::from_points(
        &[
            p(0.0, [0.0, 0.0, 0.0, 0.0]),
            p(30.0, [0.1, 0.2, 0.8, 0.0]),
            p(120.0, [0.9, 0.5, 0.1, 0.08]),
            p(255.0, [1.0, 1.0, 0.9, 0.3]),
        ],
        256,
    )
    .expect("valid colormap")
}

/// The colormap with no opacity anywhere.
pub fn transparent_tf() -> TransferFunction {
    TransferFunction::from_points(
        &[
            ControlPoint {
                value: 0.0,
                rgba: [1.0, 0.0, 0.0, 0.0],
            },
            ControlPoint {
                value: 255.0,
                rgba: [0.0, 1.0, 0.0, 0.0],
            },
        ],
        256,
    )
    .expect("valid colormap")
}

/// The whole volume as bricks of at most `max_samples` samples per axis, packed.
pub fn full_bricks(volume: &Volume, max_samples: u32, atlas_max: u32) -> (BrickTree, AtlasLayout) {
    full_bricks_margin(volume, max_samples, atlas_max, 0)
}

/// [`full_bricks`] with `margin` ghost texels around each brick in the atlas.
pub fn full_bricks_margin(
    volume: &Volume,
    max_samples: u32,
    atlas_max: u32,
    margin: u32,
) -> (BrickTree, AtlasLayout) {
    let cells = volume.cell_dims().map(|n| n as u32);
    let tb = volume.voxel_type().texel_size() as u32;
    let tree = sparsevol::core::full::build(
        cells,
        sparsevol::core::full::BrickLimit {
            max_extent: max_samples,
            budget_bytes: None,
            texel_bytes: tb,
        },
    );
    let layout = pack(
        &tree.bricks,
        PackOptions {
            max_extent: atlas_max,
            budget_bytes: None,
            pow2: false,
            texel_bytes: tb,
            margin,
        },
    )
    .expect("packing");
    (tree, layout)
}

/// Camera and slices for `orbit` over the volume, `slices` slabs.
pub fn view(
    volume: &Volume,
    tree: &BrickTree,
    layout: &AtlasLayout,
    orbit: Orbit,
    aspect: f32,
    slices: u32,
) -> (Camera, SliceGeometry) {
    let bounds = volume.world_bounds();
    let cam = Camera::orbit(bounds, orbit, aspect);
    let g = slice_frame(&scene(volume, tree, layout), &cam, Slicing::Count(slices));
    (cam, g)
}

/// The frame scene of `tree` and `layout` over `volume`, every brick drawn.
pub fn scene<'a>(volume: &Volume, tree: &'a BrickTree, layout: &'a AtlasLayout) -> FrameScene<'a> {
    FrameScene {
        tree,
        layout,
        world_from_voxel: volume.world_from_voxel(),
        bounds: volume.world_bounds(),
        drawable: None,
    }
}

/// Bricks of a tree.
pub fn bricks(tree: &BrickTree) -> &[Brick] {
    &tree.bricks
}

pub fn arc(v: Volume) -> Arc<Volume> {
    Arc::new(v)
}

/// Opaque only for values in `lo..hi` (a band; brick sets differ between bands).
pub fn band_tf(lo: f32, hi: f32) -> TransferFunction {
    let p = |value, rgba| ControlPoint { value, rgba };
    TransferFunction::from_points(
        &[
            p(0.0, [0.0, 0.0, 0.0, 0.0]),
            p(lo, [0.2, 0.3, 0.9, 0.0]),
            p(0.5 * (lo + hi), [0.9, 0.6, 0.2, 0.25]),
            p(hi, [1.0, 0.9, 0.8, 0.0]),
            p(255.0, [0.0, 0.0, 0.0, 0.0]),
        ],
        256,
    )
    .expect("valid colormap")
}

/// Every brick's atlas region, read back, holds the volume's samples byte for byte.
pub fn assert_atlas_holds_bricks(
    ctx: &Context,
    off: &mut sparsevol::gpu::Offscreen,
    volume: &Volume,
    bricks: &[Brick],
    layout: &AtlasLayout,
) {
    let tb = volume.voxel_type().texel_size();
    let atlases: Vec<Vec<u8>> = (0..layout.atlases.len())
        .map(|i| off.read_atlas(ctx, i).expect("atlas readback"))
        .collect();
    for (b, p) in bricks.iter().zip(&layout.placements) {
        // The brick's box: its samples and the ghost margin, clamped to the volume.
        let s = layout.box_size(b).map(|n| n as usize);
        let lo = b.cells.lo.map(|n| n as i64 - layout.margin as i64);
        let mut want = vec![0u8; s[0] * s[1] * s[2] * tb];
        volume.write_texels_clamped(lo, s, &mut want);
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
}
