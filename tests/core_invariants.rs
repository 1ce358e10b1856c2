//! Invariants of the CPU core: coverage and disjointness of bricks, visibility order
//! against brute force, atlas layouts, and the colormap's range-max.

use glam::Vec3;
use proptest::prelude::*;
use sparsevol::core::amr::AmrOptions;
use sparsevol::core::bricking::{self, BrickingOptions, Method};
use sparsevol::core::cost::BoxCost;
use sparsevol::core::octree::OctreeOptions;
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::relevance::Relevance;
use sparsevol::core::{
    BrickTree, ControlPoint, Interpolation, TransferFunction, Volume, VoxelData,
};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0 >> 11
    }
    fn f(&mut self) -> f32 {
        (self.next() >> 29) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f()
    }
}

/// Random soft blobs in a u8 volume: structure at several sizes, like sparse data.
fn blob_volume(dims: [usize; 3], blobs: usize, seed: u64) -> Volume {
    let data = blob_field(dims, blobs, seed)
        .iter()
        .map(|&v| v as u8)
        .collect();
    Volume::new(dims, [1.0, 1.5, 0.8], VoxelData::U8(data)).unwrap()
}

/// The same blobs in f32, values not rounded (simulation output): the bit path reads
/// them through the pyramid's codes.
fn blob_volume_f32(dims: [usize; 3], blobs: usize, seed: u64) -> Volume {
    let data = blob_field(dims, blobs, seed);
    Volume::new(dims, [1.0, 1.5, 0.8], VoxelData::F32(data)).unwrap()
}

/// The blobs' values in 0..255.
fn blob_field(dims: [usize; 3], blobs: usize, seed: u64) -> Vec<f32> {
    let mut r = Rng(seed);
    let centres: Vec<([f32; 3], f32)> = (0..blobs)
        .map(|_| {
            let c = [0, 1, 2].map(|a| r.range(0.0, dims[a] as f32));
            (c, r.range(1.0, 6.0))
        })
        .collect();
    let mut data = vec![0f32; dims.iter().product()];
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let p = [i as f32, j as f32, k as f32];
                let v: f32 = centres
                    .iter()
                    .map(|(c, rad)| {
                        let d2: f32 = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum();
                        (-d2 / (rad * rad)).exp()
                    })
                    .fold(0.0, f32::max);
                data[i + dims[0] * (j + dims[1] * k)] = v * 255.0;
            }
        }
    }
    data
}

/// The min/max pyramid of `v`, stopping before levels shorter than `min_extent`.
fn pyramid(v: &Volume, min_extent: u32) -> Pyramid {
    Pyramid::build(
        v,
        PyramidOptions {
            min_extent,
            ..Default::default()
        },
        &|_, _| {},
    )
    .unwrap()
}

fn step_tf(threshold: f32) -> TransferFunction {
    let pts = [
        ControlPoint {
            value: 0.0,
            rgba: [0.0; 4],
        },
        ControlPoint {
            value: threshold,
            rgba: [1.0, 1.0, 1.0, 0.0],
        },
        ControlPoint {
            value: threshold + 1.0,
            rgba: [1.0, 1.0, 1.0, 0.5],
        },
        ControlPoint {
            value: 255.0,
            rgba: [1.0, 1.0, 1.0, 0.5],
        },
    ];
    TransferFunction::from_points(&pts, 256).unwrap()
}

fn strategies() -> Vec<BrickingOptions> {
    let mut v = Vec::new();
    for (eff, m) in [(0.85, 8), (0.7, 4), (0.95, 2)] {
        v.push(BrickingOptions {
            method: Method::Amr,
            amr: AmrOptions {
                efficiency: eff,
                min_extent: m,
                cost: None,
            },
            ..Default::default()
        });
    }
    // The frame-cost model and its merge post-pass, one brick worth 100 and 10 cells.
    for (cells_per_brick, m) in [(100.0, 4), (10.0, 2)] {
        v.push(BrickingOptions {
            method: Method::Amr,
            amr: AmrOptions::cost_model(cost_weights(cells_per_brick), m),
            ..Default::default()
        });
    }
    for (leaf, r) in [(4, 1.0), (8, 0.5), (16, 0.0)] {
        v.push(BrickingOptions {
            method: Method::Octree,
            octree: OctreeOptions {
                leaf_size: leaf,
                merge_ratio: r,
            },
            ..Default::default()
        });
    }
    v.push(BrickingOptions {
        method: Method::Full,
        pack: sparsevol::core::PackOptions {
            max_extent: 16,
            ..Default::default()
        },
        ..Default::default()
    });
    v
}

/// Cost weights where one brick costs as much as `cells_per_brick` covered cells.
fn cost_weights(cells_per_brick: f64) -> BoxCost {
    BoxCost {
        per_brick: cells_per_brick,
        per_width: 0.5,
        per_cell: 1.0,
        per_area: 0.0,
    }
}

fn assert_bricks_disjoint_and_inside(tree: &BrickTree, cells: [u32; 3]) {
    for (i, a) in tree.bricks.iter().enumerate() {
        assert!(!a.cells.is_empty());
        assert!(
            (0..3).all(|k| a.cells.hi[k] <= cells[k]),
            "{a:?} outside {cells:?}"
        );
        for b in &tree.bricks[i + 1..] {
            assert!(!a.cells.intersects(&b.cells), "{a:?} overlaps {b:?}");
        }
    }
}

#[test]
fn every_relevant_cell_in_exactly_one_brick() {
    for (seed, float) in (0..6).flat_map(|s| [(s, false), (s, true)]) {
        let v = if float {
            blob_volume_f32([41, 33, 29], 6, seed)
        } else {
            blob_volume([41, 33, 29], 6, seed)
        };
        let label = format!("{seed}{}", if float { " f32" } else { "" });
        let pyr = pyramid(&v, 2);
        let tf = step_tf(60.0 + 20.0 * seed as f32);
        let rel = Relevance::new(&tf, &pyr, v.spacing(), 0.03);
        for opts in strategies() {
            let p = bricking::prepare(&v, &pyr, &tf, &opts).unwrap();
            let cov = bricking::coverage(&pyr, &v, &rel, &p.tree);
            assert!(
                cov.relevant_cells > 0,
                "seed {label}: no relevant cells, test is vacuous"
            );
            assert_eq!(
                cov.uncovered_relevant_cells, 0,
                "seed {label} {:?}",
                opts.method
            );
            assert_eq!(cov.overlapping_cells, 0, "seed {label} {:?}", opts.method);
            assert_bricks_disjoint_and_inside(&p.tree, pyr.finest().dims);
            if opts.method == Method::Amr
                || (opts.method == Method::Octree && opts.octree.merge_ratio >= 0.5)
            {
                assert!(
                    cov.covered_cells < cov.cells,
                    "seed {label} {:?}: sparse data covered whole",
                    opts.method
                );
            }
            assert_eq!(p.tree.back_to_front([0.0; 3]).len(), p.tree.bricks.len());
        }
    }
}

/// Slab test: does the segment `o + s·d`, `s ∈ (0, 1)`, pass through the interior of
/// the box `[lo, hi]`?
fn segment_hits_box(o: Vec3, d: Vec3, lo: Vec3, hi: Vec3) -> bool {
    let (mut t0, mut t1) = (0.0f32, 1.0f32);
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if o[a] <= lo[a] || o[a] >= hi[a] {
                return false;
            }
            continue;
        }
        let (mut ta, mut tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        t0 = t0.max(ta);
        t1 = t1.min(tb);
    }
    t1 - t0 > 1e-4
}

/// For every ordered pair of bricks, up to 6 random points of brick `b` (`to_eye_space`
/// maps a point of `boxes`' space to the eye's); when the segment from `eye` to one
/// crosses brick `a` (`hits(segment, a)`), `a` occludes `b` and must come later in the
/// back-to-front `order`. Returns the occluding pairs found.
fn check_occlusion(
    boxes: &[(Vec3, Vec3)],
    order: &[u32],
    eye: Vec3,
    r: &mut Rng,
    method: impl std::fmt::Debug,
    to_eye_space: impl Fn(Vec3) -> Vec3,
    hits: impl Fn(Vec3, (Vec3, Vec3)) -> bool,
) -> usize {
    let mut rank = vec![0; boxes.len()];
    for (i, &b) in order.iter().enumerate() {
        rank[b as usize] = i;
    }
    let mut checked = 0;
    for (ia, &a) in boxes.iter().enumerate() {
        for (ib, b) in boxes.iter().enumerate() {
            if ia == ib {
                continue;
            }
            for _ in 0..6 {
                let pb = to_eye_space(b.0 + (b.1 - b.0) * Vec3::new(r.f(), r.f(), r.f()));
                if hits(pb - eye, a) {
                    checked += 1;
                    assert!(
                        rank[ib] < rank[ia],
                        "{method:?}: brick {ia} occludes {ib} from {eye:?} but is drawn first"
                    );
                    break;
                }
            }
        }
    }
    checked
}

#[test]
fn back_to_front_matches_brute_force_occlusion() {
    let mut r = Rng(99);
    let mut checked = 0;
    for seed in 0..4 {
        let v = blob_volume([40, 30, 36], 8, 100 + seed);
        let pyr = pyramid(&v, 2);
        let tf = step_tf(70.0);
        let s = Vec3::from(v.spacing());
        let (_, hi) = v.world_bounds();
        let hi = Vec3::from(hi);
        for opts in strategies() {
            let p = bricking::prepare(&v, &pyr, &tf, &opts).unwrap();
            let boxes: Vec<(Vec3, Vec3)> = p
                .tree
                .bricks
                .iter()
                .map(|b| {
                    (
                        Vec3::from(b.cells.lo.map(|x| x as f32)) * s,
                        Vec3::from(b.cells.hi.map(|x| x as f32)) * s,
                    )
                })
                .collect();
            for e in 0..12 {
                // Half the eyes inside the volume, half outside.
                let eye = if e % 2 == 0 {
                    Vec3::new(r.f(), r.f(), r.f()) * hi
                } else {
                    (Vec3::new(r.f(), r.f(), r.f()) * 3.0 - 1.0) * hi
                };
                let order = p.tree.back_to_front((eye / s).into());
                checked += check_occlusion(
                    &boxes,
                    &order,
                    eye,
                    &mut r,
                    opts.method,
                    |pb| pb,
                    |d, a| segment_hits_box(eye, d, a.0, a.1),
                );
            }
        }
    }
    assert!(
        checked > 1000,
        "only {checked} occluding pairs found: test too weak"
    );
}

/// Whether the segment `o + t·d`, t ∈ [0, 1], crosses the parallelepiped `m·[lo, hi]`
/// (world space), by clipping against its three slabs: each slab's normal is the cross
/// product of the other two world edges, so no inverse of `m` is used.
fn segment_hits_parallelepiped(o: Vec3, d: Vec3, m: &glam::DMat4, lo: Vec3, hi: Vec3) -> bool {
    let col = |k: usize| m.col(k).truncate().as_vec3();
    let w = |p: Vec3| sparsevol::core::world::world_point(m, p);
    let (wlo, whi) = (w(lo), w(hi));
    let (mut t0, mut t1) = (0.0f32, 1.0f32);
    for a in 0..3 {
        let n = col((a + 1) % 3).cross(col((a + 2) % 3));
        let (mut s0, mut s1) = (n.dot(wlo), n.dot(whi));
        if s0 > s1 {
            std::mem::swap(&mut s0, &mut s1);
        }
        let (on, dn) = (n.dot(o), n.dot(d));
        if dn.abs() < 1e-12 {
            if on <= s0 || on >= s1 {
                return false;
            }
            continue;
        }
        let (mut ta, mut tb) = ((s0 - on) / dn, (s1 - on) / dn);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        t0 = t0.max(ta);
        t1 = t1.min(tb);
    }
    t1 - t0 > 1e-4
}

/// The kd-tree order with the eye mapped into voxel space (what `slice_frame` does) is
/// back to front in world space under an oblique, mirrored affine.
#[test]
fn back_to_front_holds_in_world_space_under_an_affine() {
    use sparsevol::core::world;
    let r3 = glam::DMat3::from_rotation_y(0.6) * glam::DMat3::from_rotation_z(-0.4);
    let m = world::from_columns(
        [
            (r3.x_axis * 1.2).to_array(),
            (r3.y_axis * -0.5).to_array(),
            (r3.z_axis * 2.0).to_array(),
        ],
        [15.0, -40.0, 7.5],
    );
    let mut r = Rng(7);
    let mut checked = 0;
    let mut v = blob_volume([40, 30, 36], 8, 123);
    v.set_world_from_voxel(m).unwrap();
    let pyr = pyramid(&v, 2);
    let tf = step_tf(70.0);
    let (lo, hi) = v.world_bounds();
    let (lo, hi) = (Vec3::from(lo), Vec3::from(hi));
    for opts in strategies() {
        let p = bricking::prepare(&v, &pyr, &tf, &opts).unwrap();
        let boxes: Vec<(Vec3, Vec3)> = p
            .tree
            .bricks
            .iter()
            .map(|b| {
                (
                    Vec3::from(b.cells.lo.map(|x| x as f32)),
                    Vec3::from(b.cells.hi.map(|x| x as f32)),
                )
            })
            .collect();
        for _ in 0..12 {
            let eye = lo + (Vec3::new(r.f(), r.f(), r.f()) * 3.0 - 1.0) * (hi - lo);
            let order = p.tree.back_to_front(world::voxel_point(&m, eye).to_array());
            checked += check_occlusion(
                &boxes,
                &order,
                eye,
                &mut r,
                opts.method,
                |pb| world::world_point(&m, pb),
                |d, a| segment_hits_parallelepiped(eye, d, &m, a.0, a.1),
            );
        }
    }
    assert!(
        checked > 300,
        "only {checked} occluding pairs: test too weak"
    );
}

#[test]
fn orthographic_order_is_back_to_front() {
    let v = blob_volume([40, 30, 36], 8, 7);
    let pyr = pyramid(&v, 2);
    let p = bricking::prepare(
        &v,
        &pyr,
        &step_tf(60.0),
        &BrickingOptions {
            amr: AmrOptions {
                min_extent: 2,
                efficiency: 0.9,
                cost: None,
            },
            ..Default::default()
        },
    )
    .unwrap();
    let dir = Vec3::new(0.3, -0.5, 0.8).normalize();
    let order = p.tree.back_to_front_ortho(dir.into());
    let mut rank = vec![0; order.len()];
    for (i, &b) in order.iter().enumerate() {
        rank[b as usize] = i;
    }
    // A far-away eye against the direction is the orthographic limit.
    let eye = Vec3::new(20.0, 15.0, 18.0) - 1e4 * dir;
    let persp = p.tree.back_to_front(eye.into());
    assert_eq!(order, persp);
    assert!(order.len() > 3);
}

fn random_tf(r: &mut Rng, n: usize, interp: Interpolation) -> TransferFunction {
    let table = (0..n)
        .map(|_| [r.f(), r.f(), r.f(), if r.f() < 0.3 { 0.0 } else { r.f() }])
        .collect();
    TransferFunction::from_table((-3.0, 17.0), table, interp)
}

/// Brute force: the max of a piecewise-linear (or nearest) table over a value range is
/// reached at an end or at an entry inside.
fn brute_max_alpha(tf: &TransferFunction, a: f32, b: f32) -> f32 {
    let mut m = tf.lookup(a)[3].max(tf.lookup(b)[3]);
    let (lo, hi) = tf.domain();
    let n = tf.table().len();
    for (i, e) in tf.table().iter().enumerate() {
        let v = lo + (hi - lo) * i as f32 / (n - 1) as f32;
        let pos = tf.position(v);
        if pos >= tf.position(a) && pos <= tf.position(b) {
            m = m.max(e[3]);
        }
    }
    m
}

#[test]
fn range_max_matches_brute_force() {
    let mut r = Rng(5);
    for n in [2, 3, 17, 256, 1000, 4096] {
        for interp in [Interpolation::Linear, Interpolation::Nearest] {
            let tf = random_tf(&mut r, n, interp);
            for _ in 0..300 {
                let (mut a, mut b) = (r.range(-5.0, 20.0), r.range(-5.0, 20.0));
                if a > b {
                    std::mem::swap(&mut a, &mut b);
                }
                let want = brute_max_alpha(&tf, a, b);
                let got = tf.max_alpha(a, b);
                assert!(
                    (got - want).abs() < 1e-5,
                    "n={n} {interp:?} [{a},{b}]: {got} vs {want}"
                );
            }
        }
    }
}

proptest! {
    #[test]
    fn range_max_property(seed in 0u64..10_000, a in -5.0f32..20.0, w in 0.0f32..25.0) {
        let mut r = Rng(seed);
        let tf = random_tf(&mut r, 1 + (seed % 300) as usize + 1, Interpolation::Linear);
        let got = tf.max_alpha(a, a + w);
        prop_assert!((got - brute_max_alpha(&tf, a, a + w)).abs() < 1e-5);
    }
}

#[test]
fn oversized_bricks_are_split_to_the_device_limit() {
    let v = blob_volume([60, 20, 20], 30, 3);
    let pyr = pyramid(&v, 2);
    let tf = step_tf(1.0);
    let rel = Relevance::new(&tf, &pyr, v.spacing(), 0.03);
    for method in [Method::Amr, Method::Octree, Method::Full] {
        let opts = BrickingOptions {
            method,
            octree: OctreeOptions {
                leaf_size: 16,
                merge_ratio: 0.0,
            },
            amr: AmrOptions {
                efficiency: 0.1,
                min_extent: 8,
                cost: None,
            },
            pack: sparsevol::core::PackOptions {
                max_extent: 9,
                budget_bytes: Some(9 * 9 * 6),
                ..Default::default()
            },
            ..Default::default()
        };
        let p = bricking::prepare(&v, &pyr, &tf, &opts).unwrap();
        assert!(p.tree.bricks.len() > 4, "{method:?}");
        for b in &p.tree.bricks {
            let s = b.cells.sample_size();
            assert!(
                s.iter().all(|&n| n <= 9) && s.iter().product::<u32>() <= 9 * 9 * 6,
                "{method:?} {s:?}"
            );
        }
        let cov = bricking::coverage(&pyr, &v, &rel, &p.tree);
        assert_eq!(
            (cov.uncovered_relevant_cells, cov.overlapping_cells),
            (0, 0),
            "{method:?}"
        );
        assert_eq!(
            p.tree.back_to_front([0.0, 50.0, 0.0]).len(),
            p.tree.bricks.len()
        );
        assert!(p.layout.atlases.iter().all(|a| a.iter().all(|&n| n <= 9)));
    }
}

#[test]
fn builtin_data_sets_are_covered_exactly_once() {
    use sparsevol::core::datasets;
    for &name in datasets::NAMES {
        let scale = if name == "blackholes" { 0.08 } else { 0.15 };
        let v = datasets::generate(name, scale, 1, &|_, _| {}).unwrap();
        let tf = datasets::default_colormap(name, &v).unwrap();
        let pyr = pyramid(&v, 4);
        let rel = Relevance::new(&tf, &pyr, v.spacing(), 0.03);
        // The pyramid-based relevance agrees with the brute-force per-cell definition.
        let brute = datasets::relevant_cells(&v, &tf, 0.03);
        assert_eq!(
            rel.all(&pyr, &v, pyr.levels.len() - 1),
            brute,
            "{name}: relevance differs from brute force"
        );
        for opts in [
            BrickingOptions {
                amr: AmrOptions {
                    efficiency: 0.85,
                    min_extent: 4,
                    cost: None,
                },
                ..Default::default()
            },
            BrickingOptions {
                amr: AmrOptions::cost_model(cost_weights(100.0), 4),
                ..Default::default()
            },
            BrickingOptions {
                method: Method::Octree,
                octree: OctreeOptions {
                    leaf_size: 8,
                    merge_ratio: 1.0,
                },
                ..Default::default()
            },
        ] {
            let p = bricking::prepare(&v, &pyr, &tf, &opts).unwrap();
            let cov = bricking::coverage(&pyr, &v, &rel, &p.tree);
            assert!(cov.relevant_cells > 0, "{name}: nothing relevant");
            assert_eq!(cov.uncovered_relevant_cells, 0, "{name} {:?}", opts.method);
            assert_eq!(cov.overlapping_cells, 0, "{name} {:?}", opts.method);
            assert_bricks_disjoint_and_inside(&p.tree, pyr.finest().dims);
        }
    }
}
