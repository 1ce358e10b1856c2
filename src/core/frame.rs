//! The per-frame CPU work of the slice renderer in one call: camera → visibility order
//! (back to front over the brick tree) → view-aligned slice polygons. Every host (the
//! CLI, the offscreen path, the examples and the tests) goes through [`slice_frame`], so
//! the eye-in-cell-units convention and the slice-spacing rule live in one place.
//!
//! World space (SPEC §13): bricks stay in voxel space and the frame goes through the
//! volume's `world_from_voxel` affine `A`. The camera, the slice planes and the slice
//! spacing are in world units; the visibility order runs on the kd-tree with the eye
//! mapped into voxel space (`A⁻¹·eye`: an affine map keeps which side of a cut plane a
//! point lies on, so the order stays back to front); a world plane `n·x = t` cuts the
//! voxel-space brick corners `p` where `n·(A·p) = t`, and the polygon vertices carry
//! `A·p` (f64, rounded once), so the GPU's world → clip transform is unchanged.

use glam::DMat4;

use super::brick::BrickTree;
use super::camera::Camera;
use super::pack::AtlasLayout;
use super::slice::{
    SliceCounts, SliceGeometry, count_slice_bricks, slice_bricks, spacing_for_slices,
};

/// How far apart the slices of a frame lie.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Slicing {
    /// This many slabs through the volume's depth along the view direction (the
    /// spacing then depends on the view direction).
    Count(u32),
    /// A fixed distance in world units.
    Spacing(f32),
}

impl Slicing {
    /// The slice spacing (world units) for `camera` over `bounds`.
    pub fn spacing(self, bounds: ([f32; 3], [f32; 3]), camera: &Camera) -> f32 {
        match self {
            Slicing::Count(n) => spacing_for_slices(bounds, camera.view_dir(), n),
            Slicing::Spacing(s) => s.max(f32::MIN_POSITIVE),
        }
    }
}

/// What stays the same from frame to frame: the bricks and where they lie.
#[derive(Clone, Copy, Debug)]
pub struct FrameScene<'a> {
    /// Bricks and their kd-tree (for the visibility order).
    pub tree: &'a BrickTree,
    /// Every brick's atlas place (texture coordinates).
    pub layout: &'a AtlasLayout,
    /// Sample index → world ([`crate::core::Volume::world_from_voxel`]).
    pub world_from_voxel: DMat4,
    /// World bounds of the volume ([`crate::core::Volume::world_bounds`]).
    pub bounds: ([f32; 3], [f32; 3]),
    /// When set, only bricks with `drawable[i]` are sliced (a renderer that is still
    /// streaming texels in says which bricks are complete on the device).
    pub drawable: Option<&'a [bool]>,
}

impl<'a> FrameScene<'a> {
    /// The scene of `tree` packed as `layout` over `volume` (its affine and world
    /// bounds), every brick drawn.
    pub fn new(volume: &crate::core::Volume, tree: &'a BrickTree, layout: &'a AtlasLayout) -> Self {
        FrameScene {
            tree,
            layout,
            world_from_voxel: volume.world_from_voxel(),
            bounds: volume.world_bounds(),
            drawable: None,
        }
    }
}

/// Slice polygons of one frame: the bricks back to front as seen from `camera`, each
/// cut by the global planes `slicing` gives (see [`slice_bricks`]).
pub fn slice_frame(scene: &FrameScene<'_>, camera: &Camera, slicing: Slicing) -> SliceGeometry {
    let (order, delta) = frame_order(scene, camera, slicing);
    slice_bricks(
        &scene.tree.bricks,
        &order,
        scene.layout,
        &scene.world_from_voxel,
        camera,
        delta,
    )
}

/// The counts of [`slice_frame`]'s geometry (`slice_frame(..).counts()`), from the same
/// ordering and per-brick slicing, without holding the geometry
/// ([`count_slice_bricks`]): for statistics and for timing the CPU's frame work.
pub fn count_frame(scene: &FrameScene<'_>, camera: &Camera, slicing: Slicing) -> SliceCounts {
    let (order, delta) = frame_order(scene, camera, slicing);
    count_slice_bricks(
        &scene.tree.bricks,
        &order,
        scene.layout,
        &scene.world_from_voxel,
        camera,
        delta,
    )
}

/// The drawable bricks back to front from `camera`, and the slice spacing.
fn frame_order(scene: &FrameScene<'_>, camera: &Camera, slicing: Slicing) -> (Vec<u32>, f32) {
    let eye_cells = super::world::voxel_point(&scene.world_from_voxel, camera.eye);
    let mut order = scene.tree.back_to_front(eye_cells.to_array());
    if let Some(d) = scene.drawable {
        order.retain(|&b| d.get(b as usize).copied().unwrap_or(false));
    }
    (order, slicing.spacing(scene.bounds, camera))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::pack::{PackOptions, pack};
    use crate::core::{CellBox, Orbit};

    fn two_bricks() -> BrickTree {
        let mut t = BrickTree::default();
        let a = t.push_leaf(CellBox::new([0, 0, 0], [4, 8, 8]));
        let b = t.push_leaf(CellBox::new([4, 0, 0], [8, 8, 8]));
        t.root = Some(t.push(crate::core::Node::Cut {
            axis: 0,
            pos: 4,
            low: a,
            high: b,
        }));
        t
    }

    #[test]
    fn drawable_mask_drops_bricks_and_count_sets_the_spacing() {
        let tree = two_bricks();
        let layout = pack(&tree.bricks, PackOptions::default()).unwrap();
        let bounds = ([0.0; 3], [8.0; 3]);
        let cam = Camera::orbit(bounds, Orbit::default(), 1.0);
        let mut scene = FrameScene {
            tree: &tree,
            layout: &layout,
            world_from_voxel: DMat4::IDENTITY,
            bounds,
            drawable: None,
        };
        let all = slice_frame(&scene, &cam, Slicing::Count(50));
        assert_eq!(all.spacing, spacing_for_slices(bounds, cam.view_dir(), 50));
        let mask = [true, false];
        scene.drawable = Some(&mask);
        let one = slice_frame(&scene, &cam, Slicing::Count(50));
        assert!(!one.vertices.is_empty() && one.vertices.len() < all.vertices.len());
        let none = [false, false];
        scene.drawable = Some(&none);
        assert!(
            slice_frame(&scene, &cam, Slicing::Spacing(0.5))
                .vertices
                .is_empty()
        );
    }

    /// The counting pass reports exactly the counts of the geometry it does not keep:
    /// real bricks, several views (near-plane clipping included), a mirroring
    /// anisotropic affine and a partial drawable mask.
    #[test]
    fn count_frame_matches_the_geometry() {
        use crate::core::bricking::{BrickingOptions, prepare};
        use crate::core::datasets;
        use crate::core::pyramid::{Pyramid, PyramidOptions};
        let v = datasets::generate("brain", 0.15, 2, &|_, _| {}).unwrap();
        let pyr = Pyramid::build(&v, PyramidOptions::default(), &|_, _| {}).unwrap();
        let tf = datasets::default_colormap("brain", &v).unwrap();
        let p = prepare(&v, &pyr, &tf, &BrickingOptions::default()).unwrap();
        assert!(p.tree.bricks.len() > 10, "{} bricks", p.tree.bricks.len());
        let mirrored = DMat4::from_cols_array(&[
            -0.7, 0.0, 0.0, 0.0, 0.0, 1.3, 0.2, 0.0, 0.0, 0.0, 0.9, 0.0, 3.0, -1.0, 2.0, 1.0,
        ]);
        let mask: Vec<bool> = (0..p.tree.bricks.len()).map(|i| i % 3 != 1).collect();
        let mut checked = 0;
        let mut w = v.clone();
        w.set_world_from_voxel(mirrored).unwrap();
        for volume in [&v, &w] {
            for drawable in [None, Some(mask.as_slice())] {
                let mut scene = FrameScene::new(volume, &p.tree, &p.layout);
                scene.drawable = drawable;
                for (i, distance) in [1.6, 0.4, 3.0].into_iter().enumerate() {
                    let orbit = Orbit {
                        azimuth_deg: 40.0 + 77.0 * i as f32,
                        elevation_deg: -30.0 + 25.0 * i as f32,
                        distance,
                    };
                    let cam = Camera::orbit(scene.bounds, orbit, 1.0);
                    assert_eq!(volume.world_from_voxel(), scene.world_from_voxel);
                    for slicing in [Slicing::Count(300), Slicing::Spacing(0.9)] {
                        let geo = slice_frame(&scene, &cam, slicing);
                        assert!(geo.polygons > 0, "{orbit:?} {slicing:?}: nothing sliced");
                        assert_eq!(
                            count_frame(&scene, &cam, slicing),
                            geo.counts(),
                            "{orbit:?} {slicing:?}"
                        );
                        checked += 1;
                    }
                }
            }
        }
        assert_eq!(checked, 24);
    }
}
