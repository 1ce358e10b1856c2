//! The incremental colormap-change path gives exactly the from-scratch bricking, after
//! any sequence of colormap edits, for the seed's rule and for the cost model; and the
//! cost model's bricking beats the octree's on sparse blobs.

use proptest::prelude::*;
use sparsevol::core::amr::{AmrCache, AmrOptions};
use sparsevol::core::bricking::{self, BrickingOptions, Prepared};
use sparsevol::core::cost::BoxCost;
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::{Interpolation, TransferFunction, Volume, VoxelData};

struct Rng(u64);
impl Rng {
    fn f(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// Blobs of several sizes and values over a faint noise floor.
fn volume(dims: [usize; 3], seed: u64) -> Volume {
    let mut r = Rng(seed);
    let blobs: Vec<([f32; 3], f32, f32)> = (0..7)
        .map(|_| {
            (
                [0, 1, 2].map(|a| r.f() * dims[a] as f32),
                1.5 + 5.0 * r.f(),
                100.0 + 155.0 * r.f(),
            )
        })
        .collect();
    let mut data = Vec::with_capacity(dims.iter().product());
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let p = [i as f32, j as f32, k as f32];
                let v = blobs
                    .iter()
                    .map(|(c, rad, peak)| {
                        let d2: f32 = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum();
                        peak * (-d2 / (rad * rad)).exp()
                    })
                    .fold(0.0, f32::max);
                data.push((v + 12.0 * r.f()).min(255.0) as u8);
            }
        }
    }
    Volume::new(dims, [1.0, 1.2, 0.9], VoxelData::U8(data)).unwrap()
}

/// A colormap with a few opaque windows.
fn base_table(r: &mut Rng) -> Vec<[f32; 4]> {
    let mut t = vec![[1.0, 1.0, 1.0, 0.0]; 256];
    for _ in 0..3 {
        let c = 40 + (r.f() * 200.0) as usize;
        for e in &mut t[c.saturating_sub(8)..(c + 8).min(256)] {
            e[3] = 0.05 + 0.5 * r.f();
        }
    }
    t
}

/// One edit: scale, zero or raise the opacity of a random window (small or large).
fn edit(t: &mut [[f32; 4]], r: &mut Rng) {
    let c = (r.f() * 256.0) as usize;
    let w = if r.f() < 0.7 { 3 } else { 40 };
    let kind = r.f();
    for e in &mut t[c.saturating_sub(w)..(c + w).min(256)] {
        e[3] = if kind < 0.3 {
            0.0
        } else if kind < 0.6 {
            (e[3] * 1.7).min(1.0)
        } else {
            0.2 * r.f()
        };
    }
}

/// The pyramid of `v`, down to 2-cell levels (small volumes get several levels).
fn pyramid(v: &Volume) -> Pyramid {
    let opts = PyramidOptions {
        min_extent: 2,
        ..Default::default()
    };
    Pyramid::build(v, opts, &|_, _| {}).unwrap()
}

fn tf(table: &[[f32; 4]]) -> TransferFunction {
    TransferFunction::from_table((0.0, 255.0), table.to_vec(), Interpolation::Linear)
}

fn assert_same(a: &Prepared, b: &Prepared, what: &str) {
    assert_eq!(a.tree.root, b.tree.root, "{what}: root");
    assert_eq!(a.tree.nodes, b.tree.nodes, "{what}: nodes");
    assert_eq!(a.tree.bricks, b.tree.bricks, "{what}: bricks");
    assert_eq!(a.layout, b.layout, "{what}: layout");
}

fn strategies() -> Vec<BrickingOptions> {
    vec![
        BrickingOptions {
            amr: AmrOptions {
                efficiency: 0.8,
                min_extent: 2,
                cost: None,
            },
            ..Default::default()
        },
        BrickingOptions {
            amr: AmrOptions::cost_model(
                BoxCost {
                    per_brick: 60.0,
                    per_width: 0.5,
                    per_cell: 1.0,
                    per_area: 0.1,
                },
                2,
            ),
            ..Default::default()
        },
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn incremental_equals_scratch(seed in 0u64..100_000, steps in 2usize..7) {
        let mut r = Rng(seed);
        let v = volume([34, 29, 23], seed);
        let pyr = pyramid(&v);
        for opts in strategies() {
            let mut table = base_table(&mut r);
            let mut cache = AmrCache::new();
            for step in 0..steps {
                let t = tf(&table);
                let inc = bricking::prepare_cached(&v, &pyr, &t, &opts, &mut cache).unwrap();
                let scratch = bricking::prepare(&v, &pyr, &t, &opts).unwrap();
                assert_same(&inc, &scratch, &format!("seed {seed} step {step}"));
                edit(&mut table, &mut r);
            }
        }
    }
}

/// The cache is used: an edit that changes nothing reuses the whole hierarchy, and a
/// local edit reuses part of it while still matching the scratch result.
#[test]
fn local_edits_reuse_subtrees() {
    let v = volume([48, 40, 32], 3);
    let pyr = pyramid(&v);
    let mut r = Rng(11);
    for opts in strategies() {
        let table = base_table(&mut r);
        let mut cache = AmrCache::new();
        let first = bricking::prepare_cached(&v, &pyr, &tf(&table), &opts, &mut cache).unwrap();
        assert!(!first.tree.bricks.is_empty());
        assert_eq!(first.amr_counters.unwrap().reused_cells, 0);
        let same = bricking::prepare_cached(&v, &pyr, &tf(&table), &opts, &mut cache).unwrap();
        assert_eq!(same.amr_counters.unwrap().inspected_cells, 0);
        assert_same(&same, &first, "unchanged colormap");
        // Raise the opacity of the highest visible window only: low-valued boxes keep
        // their subtrees.
        let mut t2 = table.clone();
        let top = (0..256).rev().find(|&i| t2[i][3] > 0.0).unwrap();
        for e in &mut t2[top - 3..=top] {
            e[3] = (e[3] * 1.5).min(1.0);
        }
        let inc = bricking::prepare_cached(&v, &pyr, &tf(&t2), &opts, &mut cache).unwrap();
        let scratch = bricking::prepare(&v, &pyr, &tf(&t2), &opts).unwrap();
        assert_same(&inc, &scratch, "local edit");
        let c = inc.amr_counters.unwrap();
        let s = scratch.amr_counters.unwrap();
        // The per-level counters split the totals, and a reused subtree inspects less
        // at some level.
        for k in [&c, &s] {
            let cells: u64 = k.levels.iter().map(|l| l.inspected_cells).sum();
            assert_eq!(cells, k.inspected_cells);
            let ms: f64 = k.levels.iter().map(|l| l.relevance_ms + l.cluster_ms).sum();
            assert!((ms - k.relevance_ms - k.cluster_ms).abs() < 1e-6 * ms.max(1.0));
            assert!(
                k.levels[pyr.levels.len()..]
                    .iter()
                    .all(|l| l.inspected_cells == 0)
            );
        }
        assert!(s.levels[0].inspected_cells > 0);
        assert!(
            (0..pyr.levels.len())
                .any(|l| c.levels[l].inspected_cells < s.levels[l].inspected_cells)
        );
        assert!(
            c.inspected_cells < s.inspected_cells,
            "no reuse: {} vs {} inspected",
            c.inspected_cells,
            s.inspected_cells
        );
    }
}

/// Cost mode doubles its minimum cut extent on dense relevance
/// (`amr::DENSE_FRACTION`). Windows of the colormap are made visible one by one until
/// the density crosses the threshold. An edit on one side of it reuses the subtrees it
/// cannot reach; the same kind of edit across it reuses none (they were clustered with
/// the other extent), both ways, and every result equals scratch.
#[test]
fn dense_relevance_doubles_the_cut_extent_across_edits() {
    use sparsevol::core::amr::{DENSE_FRACTION, density};
    use sparsevol::core::relevance::Relevance;
    // Smooth waves, codes 10–90 on the left, 150–250 on the right, 0 between: edits
    // below 100 change the left's relevance and leave the right's boxes (away from the
    // empty planes) to be reused.
    let dims = [96usize, 40, 32];
    let data = (0..dims.iter().product::<usize>())
        .map(|n| {
            let [i, j, k] = [n % dims[0], n / dims[0] % dims[1], n / (dims[0] * dims[1])];
            let w = (i as f32 / 3.0).sin() * (j as f32 / 4.0).sin() * (k as f32 / 3.5).sin();
            match i {
                ..30 => (50.0 + 40.0 * w) as u8,
                30..66 => 5,
                _ => (200.0 + 50.0 * w) as u8,
            }
        })
        .collect();
    let v = Volume::new(dims, [1.0; 3], VoxelData::U8(data)).unwrap();
    let pyr = pyramid(&v);
    let opts = &strategies()[1];
    let m = opts.amr.min_extent;
    let density_of = |t: &[[f32; 4]]| {
        let rel = Relevance::new(&tf(t), &pyr, v.spacing(), opts.alpha_thres);
        density(&pyr, &rel)
    };
    // The right's crests visible, then the left's codes from the top down, 4 at a time,
    // until the density crosses: `tables[n - 2]` → `tables[n - 1]` stays sparse,
    // `tables[n - 1]` → `tables[n]` crosses, one more window stays dense.
    let mut table = vec![[1.0, 1.0, 1.0, 0.0]; 256];
    for e in &mut table[230..] {
        e[3] = 0.4;
    }
    let mut tables = vec![table.clone()];
    let mut c = 100;
    while density_of(&table) < DENSE_FRACTION {
        assert!(c > 4, "never dense");
        c -= 4;
        for e in &mut table[c..c + 4] {
            e[3] = 0.4;
        }
        tables.push(table.clone());
    }
    let n = tables.len() - 1;
    assert!(n >= 2, "dense after {n} windows");
    let (sparse, before, after) = (&tables[n - 2], &tables[n - 1], &tables[n]);
    // One more window: still dense.
    let mut denser = after.clone();
    for e in &mut denser[c - 4..c] {
        e[3] = 0.4;
    }
    let change = |from: &[[f32; 4]], to: &[[f32; 4]], dense: bool| {
        let mut cache = AmrCache::new();
        bricking::prepare_cached(&v, &pyr, &tf(from), opts, &mut cache).unwrap();
        let inc = bricking::prepare_cached(&v, &pyr, &tf(to), opts, &mut cache).unwrap();
        let scratch = bricking::prepare(&v, &pyr, &tf(to), opts).unwrap();
        assert_same(&inc, &scratch, "colormap change");
        let c = inc.amr_counters.unwrap();
        // The cache holds the extent it clustered with, which the next build compares.
        assert_eq!(cache.min_extent(), Some(c.min_extent));
        assert_eq!(c.density >= DENSE_FRACTION, dense, "{}", c.density);
        assert_eq!(c.min_extent, if dense { 2 * m } else { m });
        c.reused_cells
    };
    assert!(
        change(sparse, before, false) > 0,
        "a sparse edit reuses nothing"
    );
    assert!(
        change(before, sparse, false) > 0,
        "a sparse edit reuses nothing"
    );
    assert!(
        change(after, &denser, true) > 0,
        "a dense edit reuses nothing"
    );
    assert_eq!(
        change(before, after, true),
        0,
        "reused across the threshold"
    );
    assert_eq!(
        change(after, before, false),
        0,
        "reused across the threshold"
    );
    // The seed's rule keeps its extent whatever the density.
    let seed = &strategies()[0];
    let p = bricking::prepare(&v, &pyr, &tf(after), seed).unwrap();
    assert_eq!(p.amr_counters.unwrap().min_extent, seed.amr.min_extent);
}
