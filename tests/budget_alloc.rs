//! The memory gate's estimate ([`sparsevol::core::budget`]) against what is actually
//! allocated: a counting global allocator records the peak of live heap bytes of each
//! stage (generating the samples, the pyramid, relevance and clustering, coverage,
//! slicing a frame, counting a frame's slices), and each must stay within the part of
//! the estimate that stage is charged to. One test in this binary, so that no other
//! test allocates meanwhile.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

use sparsevol::core::amr::AmrOptions;
use sparsevol::core::bricking::{self, BrickingOptions, Method};
use sparsevol::core::budget::{self, Estimate};
use sparsevol::core::cost::{CostModel, FrameShape};
use sparsevol::core::frame::{FrameScene, Slicing, count_frame, slice_frame};
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::relevance::Relevance;
use sparsevol::core::{Camera, Orbit, Volume, VoxelData, datasets};

struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grew(n: usize) {
    let now = LIVE.fetch_add(n, Relaxed) + n;
    PEAK.fetch_max(now, Relaxed);
}

// SAFETY: every call forwards to the system allocator with the caller's layout; the
// counters only observe sizes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        // SAFETY: forwarded as given.
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            grew(l.size());
        }
        p
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        // SAFETY: forwarded as given.
        let p = unsafe { System.alloc_zeroed(l) };
        if !p.is_null() {
            grew(l.size());
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        LIVE.fetch_sub(l.size(), Relaxed);
        // SAFETY: forwarded as given.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        // SAFETY: forwarded as given.
        let q = unsafe { System.realloc(p, l, new) };
        if !q.is_null() {
            // Old and new block both live during the move: count the new one first.
            grew(new);
            LIVE.fetch_sub(l.size(), Relaxed);
        }
        q
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f`; its result and the peak of live bytes above those live at its start.
fn stage<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let start = LIVE.load(Relaxed);
    PEAK.store(start, Relaxed);
    let r = f();
    (r, PEAK.load(Relaxed).saturating_sub(start) as u64)
}

fn part(e: &Estimate, name: &str) -> u64 {
    e.parts
        .iter()
        .filter(|(n, _)| *n == name)
        .map(|(_, b)| b)
        .sum()
}

/// Hostile relevance, samples at 0 or 200: `checker`, a 3D checkerboard of 3-sample
/// cubes (many small boxes); `planes`, one-sample planes every 5 along x (thin
/// regions, whose bit rows are mostly padding); `dots`, single samples on a lattice of
/// spacing 7 (a brick per dot: the most bricks per cell of the spacings tried); `noise`, a third of the samples at random.
fn hostile(name: &str, dims: [usize; 3]) -> Volume {
    let mut data = Vec::with_capacity(dims.iter().product());
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let on = match name {
                    "checker" => (x / 3 + y / 3 + z / 3) % 2 == 0,
                    "planes" => x % 5 == 0,
                    "dots" => x % 7 == 0 && y % 7 == 0 && z % 7 == 0,
                    _ => (s >> 33).is_multiple_of(3),
                };
                data.push(if on { 200u8 } else { 0 });
            }
        }
    }
    Volume::new(dims, [1.0; 3], VoxelData::U8(data)).unwrap()
}

const HOSTILE: [&str; 4] = ["checker", "planes", "dots", "noise"];

#[test]
fn the_estimate_covers_what_each_stage_allocates() {
    let pyr_opts = PyramidOptions::default();
    let mut worst_tag_ratio = 0f64;
    for (name, scale) in [
        ("brain", 0.35),
        ("neurons", 0.3),
        ("vessels", 0.25),
        ("checker", 0.0),
        ("planes", 0.0),
        ("dots", 0.0),
        ("noise", 0.0),
    ] {
        let dims = if HOSTILE.contains(&name) {
            [250, 200, 120]
        } else {
            datasets::dims_at(name, scale).unwrap()
        };
        let plan = budget::preparation(dims, &pyr_opts);
        let scratch = part(&plan, "scratch");
        let samples = dims.iter().map(|&n| n as u64).product::<u64>();
        let (volume, generated) = stage(|| {
            if HOSTILE.contains(&name) {
                hostile(name, dims)
            } else {
                datasets::generate(name, scale, 1, &|_, _| {}).unwrap()
            }
        });
        assert_eq!(volume.bytes(), samples);
        let generator = if HOSTILE.contains(&name) {
            0
        } else {
            datasets::GENERATOR_BYTES
        };
        assert!(
            generated <= samples + generator + scratch,
            "{name}: generating allocated {generated} B, the gate counts {samples} + \
             {generator} + {scratch}"
        );
        let (pyramid, pyr) = stage(|| Pyramid::build(&volume, pyr_opts, &|_, _| {}).unwrap());
        assert_eq!(pyramid.bytes(), part(&plan, "pyramid"), "{name}");
        assert!(
            pyr <= part(&plan, "pyramid") + scratch,
            "{name}: the pyramid allocated {pyr} B, the gate counts {} + {scratch}",
            part(&plan, "pyramid")
        );
        let tf = if HOSTILE.contains(&name) {
            datasets::default_colormap("brain", &volume).unwrap()
        } else {
            datasets::default_colormap(name, &volume).unwrap()
        };
        let cells: u64 = dims.iter().map(|&n| n as u64 - 1).product();
        let shape = FrameShape::new(
            [0, 1, 2].map(|a| dims[a] as u32 - 1),
            [1.0; 3],
            300,
            764,
            793,
        );
        let strategies = [
            ("seed", BrickingOptions::default()),
            (
                "cost",
                BrickingOptions {
                    amr: AmrOptions::cost_model(CostModel::lavapipe().weights(&shape), 4),
                    ..Default::default()
                },
            ),
            (
                "octree",
                BrickingOptions {
                    method: Method::Octree,
                    ..Default::default()
                },
            ),
        ];
        for (method, opts) in strategies {
            let (p, prep) = stage(|| bricking::prepare(&volume, &pyramid, &tf, &opts).unwrap());
            assert!(
                !p.tree.bricks.is_empty(),
                "{name} {method}: no bricks, vacuous"
            );
            let tags = part(&plan, "tags");
            assert!(
                prep <= tags + scratch,
                "{name} {method}: preparing allocated {prep} B, the gate counts tags {tags} + {scratch}"
            );
            worst_tag_ratio = worst_tag_ratio.max(prep as f64 / cells as f64);
            eprintln!(
                "{name} {dims:?} {method}: {} bricks; generate {generated} B ({samples} samples), \
                 pyramid {pyr} B, prepare {prep} B = {:.3} B/cell (bound {})",
                p.tree.bricks.len(),
                prep as f64 / cells as f64,
                budget::TAG_BYTES_PER_CELL
            );
            let rel = Relevance::new(&tf, &pyramid, volume.spacing(), opts.alpha_thres);
            let (_, cov) = stage(|| bricking::coverage(&pyramid, &volume, &rel, &p.tree));
            assert!(cov <= scratch, "{name}: coverage allocated {cov} B");
            let scene = FrameScene::new(&volume, &p.tree, &p.layout);
            for (i, slices) in [(0, 300u32), (1, 1200)] {
                let orbit = Orbit {
                    azimuth_deg: 30.0 + 50.0 * i as f32,
                    elevation_deg: 20.0,
                    distance: 1.6,
                };
                let cam = Camera::orbit(volume.world_bounds(), orbit, 1.0);
                let slicing = Slicing::Count(slices);
                let delta = slicing.spacing(volume.world_bounds(), &cam) as f64;
                let bound = budget::slice_polygon_bound(&p.tree.bricks, volume.spacing(), delta);
                let e = budget::slice_geometry(bound, p.tree.bricks.len() as u64);
                let (geo, sliced) = stage(|| slice_frame(&scene, &cam, slicing));
                assert!(geo.polygons > 0 && geo.polygons as u64 <= bound, "{name}");
                assert!(
                    sliced <= e.total() + scratch,
                    "{name} {slices} slices: slicing allocated {sliced} B, the gate counts {} + {scratch}",
                    e.total()
                );
                let (counts, counted) = stage(|| count_frame(&scene, &cam, slicing));
                assert_eq!(counts, geo.counts());
                let brick_bytes = p.tree.bricks.len() as u64 * budget::SLICE_BYTES_PER_BRICK;
                assert!(
                    counted <= brick_bytes + scratch,
                    "{name}: counting slices allocated {counted} B"
                );
            }
        }
    }
    eprintln!("worst preparation: {worst_tag_ratio:.3} B per cell");
}
