//! The AMR hierarchy by Berger–Rigoutsos signature clustering (SPEC §4.1).
//!
//! The domain is clustered at the coarsest pyramid level; every accepted box is mapped
//! to the next finer level and clustered again inside itself, down to the finest level,
//! whose accepted boxes are the bricks. Relevance is only ever evaluated inside the boxes
//! accepted one level up, which keeps a colormap change cheap on sparse data.
//!
//! Cut selection is the variant we call **sparsevol-1** (libraries differ, so the tests
//! pin this one):
//! - a cut at plane `p` of a box of length `n` on an axis is admissible iff
//!   `m ≤ p ≤ n − m` (both halves keep at least `m` cells);
//! - holes first: a zero of a signature strictly inside the box; the admissible cut
//!   next to a zero plane that is nearest the box centre wins (ties: lower axis);
//! - else inflections: a sign change of the Laplacian `Δ(i) = Σ(i−1) − 2Σ(i) + Σ(i+1)`
//!   between `i` and `i+1` (for `1 ≤ i`, `i + 1 ≤ n − 2`) proposes the cut `p = i + 1`
//!   with strength `|Δ(i+1) − Δ(i)|`; the strongest admissible one over all three axes
//!   wins, ties to the one nearest the centre, then the lower axis. Unlike AMReX, no
//!   crossings are ignored for being near an end or weak: admissibility alone filters;
//! - else bisect the longest axis (ties: lower axis), if admissible; else accept.

use std::time::Instant;

use super::brick::{BrickTree, CellBox, Node};
use super::pyramid::{Level, Pyramid};
use super::relevance::Relevance;

/// Clustering parameters.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct AmrOptions {
    /// Accept a box when tagged cells / cells ≥ this (η).
    pub efficiency: f32,
    /// Minimum extent `m` of a box side created by a cut, in cells of the level.
    pub min_extent: u32,
}

impl Default for AmrOptions {
    fn default() -> Self {
        AmrOptions {
            efficiency: 0.85,
            min_extent: 8,
        }
    }
}

/// What a cut chose and why (exposed for tests and diagnostics).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CutKind {
    Hole,
    Inflection,
    Bisect,
}

/// Counters of one clustering run.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct AmrCounters {
    /// Cells whose relevance was evaluated, over all levels.
    pub inspected_cells: u64,
    pub holes: u32,
    pub inflections: u32,
    pub bisections: u32,
    /// CPU milliseconds spent evaluating relevance (tagging), summed over threads.
    pub relevance_ms: f64,
    /// CPU milliseconds spent in signature clustering, summed over threads.
    pub cluster_ms: f64,
}

/// Tags of a region at one level, x fastest, addressed in level coordinates.
pub struct TagGrid {
    pub region: CellBox,
    pub tags: Vec<bool>,
}

impl TagGrid {
    /// Signatures of `b` (number of tags per plane, per axis).
    fn signatures(&self, b: &CellBox) -> [Vec<u32>; 3] {
        let s = b.size();
        let mut sig = [
            vec![0u32; s[0] as usize],
            vec![0u32; s[1] as usize],
            vec![0u32; s[2] as usize],
        ];
        let rs = self.region.size();
        for k in b.lo[2]..b.hi[2] {
            for j in b.lo[1]..b.hi[1] {
                let row = ((b.lo[0] - self.region.lo[0])
                    + rs[0] * ((j - self.region.lo[1]) + rs[1] * (k - self.region.lo[2])))
                    as usize;
                let mut n = 0;
                for (i, &t) in self.tags[row..row + s[0] as usize].iter().enumerate() {
                    if t {
                        sig[0][i] += 1;
                        n += 1;
                    }
                }
                sig[1][(j - b.lo[1]) as usize] += n;
                sig[2][(k - b.lo[2]) as usize] += n;
            }
        }
        sig
    }
}

/// Berger–Rigoutsos on one tag grid: the accepted boxes (level coordinates) as a kD tree
/// of cuts. `accept(tree, box)` makes the node of an accepted box.
pub struct Clusterer<'t> {
    pub opts: AmrOptions,
    pub grid: &'t TagGrid,
    pub counters: AmrCounters,
}

/// A kD tree over level coordinates, before mapping to the finest level.
#[derive(Clone, Debug, PartialEq)]
pub enum Cluster {
    Box(CellBox),
    Cut {
        axis: u8,
        pos: u32,
        kind: CutKind,
        low: Box<Cluster>,
        high: Box<Cluster>,
    },
}

impl Cluster {
    /// The accepted boxes, low side first.
    pub fn boxes(&self) -> Vec<CellBox> {
        let mut out = Vec::new();
        fn walk(c: &Cluster, out: &mut Vec<CellBox>) {
            match c {
                Cluster::Box(b) => out.push(*b),
                Cluster::Cut { low, high, .. } => {
                    walk(low, out);
                    walk(high, out);
                }
            }
        }
        walk(self, &mut out);
        out
    }
}

impl<'t> Clusterer<'t> {
    /// Clusters the tags of `b` (level coordinates inside the grid's region).
    pub fn cluster(&mut self, b: CellBox) -> Option<Cluster> {
        let sig = self.grid.signatures(&b);
        // Shrink to the bounding box of the tags: empty planes at the ends go, and the
        // other axes' signatures are unchanged by removing empty planes.
        let mut lo = b.lo;
        let mut hi = b.hi;
        let mut trimmed: [&[u32]; 3] = [&[], &[], &[]];
        for a in 0..3 {
            let first = sig[a].iter().position(|&n| n > 0)?;
            let last = sig[a].iter().rposition(|&n| n > 0)?;
            lo[a] = b.lo[a] + first as u32;
            hi[a] = b.lo[a] + last as u32 + 1;
            trimmed[a] = &sig[a][first..=last];
        }
        let bx = CellBox::new(lo, hi);
        let tagged: u64 = trimmed[0].iter().map(|&n| n as u64).sum();
        let m = self.opts.min_extent.max(1);
        let size = bx.size();
        let efficient = tagged as f64 >= self.opts.efficiency as f64 * bx.volume() as f64;
        if efficient || size.iter().all(|&n| n < 2 * m) {
            return Some(Cluster::Box(bx));
        }
        let Some((axis, p, kind)) = choose_cut(&trimmed, m) else {
            return Some(Cluster::Box(bx));
        };
        match kind {
            CutKind::Hole => self.counters.holes += 1,
            CutKind::Inflection => self.counters.inflections += 1,
            CutKind::Bisect => self.counters.bisections += 1,
        }
        let pos = bx.lo[axis] + p;
        let (mut low, mut high) = (bx, bx);
        low.hi[axis] = pos;
        high.lo[axis] = pos;
        match (self.cluster(low), self.cluster(high)) {
            (Some(l), Some(h)) => Some(Cluster::Cut {
                axis: axis as u8,
                pos,
                kind,
                low: Box::new(l),
                high: Box::new(h),
            }),
            (Some(c), None) | (None, Some(c)) => Some(c),
            (None, None) => None,
        }
    }
}

/// The cut for signatures of a box that must be split, per the sparsevol-1 rules.
pub fn choose_cut(sig: &[&[u32]; 3], m: u32) -> Option<(usize, u32, CutKind)> {
    let admissible = |n: usize, p: usize| p >= m as usize && p + m as usize <= n;
    let centre_dist = |n: usize, p: usize| (2 * p).abs_diff(n);
    // Holes.
    let mut best: Option<(usize, usize, usize)> = None; // (dist, axis, p)
    for (a, s) in sig.iter().enumerate() {
        let n = s.len();
        for i in 1..n.saturating_sub(1) {
            if s[i] != 0 {
                continue;
            }
            for p in [i, i + 1] {
                if admissible(n, p) {
                    let d = centre_dist(n, p);
                    if best.is_none_or(|(bd, _, _)| d < bd) {
                        best = Some((d, a, p));
                    }
                }
            }
        }
    }
    if let Some((_, a, p)) = best {
        return Some((a, p as u32, CutKind::Hole));
    }
    // Inflections.
    let mut best: Option<(i64, usize, usize, usize)> = None; // (jump, dist, axis, p)
    for (a, s) in sig.iter().enumerate() {
        let n = s.len();
        if n < 4 {
            continue;
        }
        let lap = |i: usize| s[i - 1] as i64 - 2 * s[i] as i64 + s[i + 1] as i64;
        for i in 1..n - 2 {
            let (d0, d1) = (lap(i), lap(i + 1));
            if (d0 < 0 && d1 > 0) || (d0 > 0 && d1 < 0) {
                let p = i + 1;
                if !admissible(n, p) {
                    continue;
                }
                let jump = (d1 - d0).abs();
                let dist = centre_dist(n, p);
                let better = match best {
                    None => true,
                    Some((bj, bd, _, _)) => jump > bj || (jump == bj && dist < bd),
                };
                if better {
                    best = Some((jump, dist, a, p));
                }
            }
        }
    }
    if let Some((_, _, a, p)) = best {
        return Some((a, p as u32, CutKind::Inflection));
    }
    // Bisection of the longest axis.
    let a = (0..3).max_by_key(|&a| (sig[a].len(), std::cmp::Reverse(a)))?;
    let n = sig[a].len();
    admissible(n, n / 2).then_some((a, (n / 2) as u32, CutKind::Bisect))
}

/// The result of building a hierarchy.
pub struct AmrResult {
    pub tree: BrickTree,
    pub counters: AmrCounters,
}

impl std::ops::AddAssign for AmrCounters {
    fn add_assign(&mut self, o: Self) {
        self.inspected_cells += o.inspected_cells;
        self.holes += o.holes;
        self.inflections += o.inflections;
        self.bisections += o.bisections;
        self.relevance_ms += o.relevance_ms;
        self.cluster_ms += o.cluster_ms;
    }
}

/// The hierarchy while it is built in parallel, before it is flattened into a tree.
enum Sub {
    Leaf(CellBox),
    Nest(CellBox, Box<Sub>),
    Cut {
        axis: u8,
        pos: u32,
        low: Box<Sub>,
        high: Box<Sub>,
    },
}

/// Builds the AMR hierarchy for a colormap's relevance over the pyramid. Independent
/// boxes are refined in parallel (rayon); the result does not depend on the thread count.
pub fn build(pyramid: &Pyramid, relevance: &Relevance, opts: AmrOptions) -> AmrResult {
    let coarsest = &pyramid.levels[0];
    let domain = CellBox::new([0; 3], coarsest.dims);
    let (sub, counters) = refine(pyramid, 0, domain, relevance, opts);
    let mut tree = BrickTree {
        levels: pyramid.levels.len() as u32,
        ..Default::default()
    };
    tree.root = sub.map(|s| flatten(&s, &mut tree));
    AmrResult { tree, counters }
}

fn flatten(s: &Sub, tree: &mut BrickTree) -> u32 {
    match s {
        Sub::Leaf(b) => tree.push_leaf(*b),
        Sub::Nest(region, child) => {
            let child = flatten(child, tree);
            tree.push(Node::Nest {
                region: *region,
                child,
            })
        }
        Sub::Cut {
            axis,
            pos,
            low,
            high,
        } => {
            let low = flatten(low, tree);
            let high = flatten(high, tree);
            tree.push(Node::Cut {
                axis: *axis,
                pos: *pos,
                low,
                high,
            })
        }
    }
}

/// Clusters `region` at level `l` and refines every accepted box at the finer levels.
fn refine(
    pyramid: &Pyramid,
    l: usize,
    region: CellBox,
    relevance: &Relevance,
    opts: AmrOptions,
) -> (Option<Sub>, AmrCounters) {
    let level = &pyramid.levels[l];
    let t = Instant::now();
    let grid = TagGrid {
        region,
        tags: relevance.tags(level, &region),
    };
    let t1 = Instant::now();
    let mut c = Clusterer {
        opts,
        grid: &grid,
        counters: AmrCounters::default(),
    };
    let cluster = c.cluster(region);
    let mut counters = c.counters;
    counters.inspected_cells += region.volume();
    counters.relevance_ms += (t1 - t).as_secs_f64() * 1e3;
    counters.cluster_ms += t1.elapsed().as_secs_f64() * 1e3;
    drop(grid);
    let Some(cluster) = cluster else {
        return (None, counters);
    };
    let (sub, more) = descend(pyramid, l, &cluster, relevance, opts);
    counters += more;
    (sub, counters)
}

/// Turns a level's clustering into hierarchy nodes; the two sides of a cut, and so all
/// accepted boxes, are refined in parallel.
fn descend(
    pyramid: &Pyramid,
    l: usize,
    cluster: &Cluster,
    relevance: &Relevance,
    opts: AmrOptions,
) -> (Option<Sub>, AmrCounters) {
    let level = &pyramid.levels[l];
    let finest = pyramid.finest();
    match cluster {
        Cluster::Box(b) => {
            let region = to_finest(level, finest, b);
            if l + 1 == pyramid.levels.len() {
                return (Some(Sub::Leaf(region)), AmrCounters::default());
            }
            let sub = map_to_finer(level, &pyramid.levels[l + 1], b);
            let (child, counters) = refine(pyramid, l + 1, sub, relevance, opts);
            (child.map(|c| Sub::Nest(region, Box::new(c))), counters)
        }
        Cluster::Cut {
            axis,
            pos,
            low,
            high,
            ..
        } => {
            let a = *axis as usize;
            let fpos = (pos * level.scale[a]).min(finest.dims[a]);
            let ((lo, mut counters), (hi, c2)) = rayon::join(
                || descend(pyramid, l, low, relevance, opts),
                || descend(pyramid, l, high, relevance, opts),
            );
            counters += c2;
            let sub = match (lo, hi) {
                (Some(low), Some(high)) => Some(Sub::Cut {
                    axis: *axis,
                    pos: fpos,
                    low: Box::new(low),
                    high: Box::new(high),
                }),
                (Some(n), None) | (None, Some(n)) => Some(n),
                (None, None) => None,
            };
            (sub, counters)
        }
    }
}

/// A box of `level` cells in the coordinates of the finer level `next`.
fn map_to_finer(level: &Level, next: &Level, b: &CellBox) -> CellBox {
    let f: [u32; 3] = [0, 1, 2].map(|a| level.scale[a] / next.scale[a]);
    CellBox::new(
        [0, 1, 2].map(|a| (b.lo[a] * f[a]).min(next.dims[a])),
        [0, 1, 2].map(|a| (b.hi[a] * f[a]).min(next.dims[a])),
    )
}

/// A box of `level` cells in finest-cell coordinates.
pub fn to_finest(level: &Level, finest: &Level, b: &CellBox) -> CellBox {
    CellBox::new(
        [0, 1, 2].map(|a| (b.lo[a] * level.scale[a]).min(finest.dims[a])),
        [0, 1, 2].map(|a| (b.hi[a] * level.scale[a]).min(finest.dims[a])),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(dims: [u32; 3], mut tagged: impl FnMut(u32, u32, u32) -> bool) -> TagGrid {
        let mut tags = Vec::new();
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    tags.push(tagged(i, j, k));
                }
            }
        }
        TagGrid {
            region: CellBox::new([0; 3], dims),
            tags,
        }
    }

    fn run(g: &TagGrid, opts: AmrOptions) -> Option<Cluster> {
        let mut c = Clusterer {
            opts,
            grid: g,
            counters: AmrCounters::default(),
        };
        c.cluster(g.region)
    }

    #[test]
    fn two_separated_blobs_cut_at_the_hole() {
        let g = grid([40, 12, 12], |i, j, k| {
            let a = (2..10).contains(&i) && (2..10).contains(&j) && (2..10).contains(&k);
            let b = (25..35).contains(&i) && (1..9).contains(&j) && (3..11).contains(&k);
            a || b
        });
        let c = run(&g, AmrOptions::default()).unwrap();
        let Cluster::Cut { axis, kind, .. } = &c else {
            panic!("{c:?}")
        };
        assert_eq!((*axis, *kind), (0, CutKind::Hole));
        assert_eq!(
            c.boxes(),
            vec![
                CellBox::new([2, 2, 2], [10, 10, 10]),
                CellBox::new([25, 1, 3], [35, 9, 11])
            ]
        );
    }

    #[test]
    fn l_shape_cuts_at_the_inflection() {
        // Efficiency 3/4 < η; no holes; the signatures step at 16 on x and y.
        let g = grid([32, 32, 8], |i, j, _| i < 16 || j < 16);
        let c = run(&g, AmrOptions::default()).unwrap();
        let Cluster::Cut {
            axis, pos, kind, ..
        } = &c
        else {
            panic!("{c:?}")
        };
        // Equal jumps on x and y at equal distance from the centre: the lower axis wins.
        assert_eq!((*axis, *pos, *kind), (0, 16, CutKind::Inflection));
        assert_eq!(
            c.boxes(),
            vec![
                CellBox::new([0, 0, 0], [16, 32, 8]),
                CellBox::new([16, 0, 0], [32, 16, 8])
            ]
        );
    }

    #[test]
    fn full_box_is_accepted_whole() {
        let g = grid([30, 20, 10], |_, _, _| true);
        assert_eq!(
            run(&g, AmrOptions::default()),
            Some(Cluster::Box(CellBox::new([0; 3], [30, 20, 10])))
        );
        assert_eq!(
            run(&grid([5, 5, 5], |_, _, _| false), AmrOptions::default()),
            None
        );
    }

    #[test]
    fn box_thinner_than_m_is_never_split() {
        // Two blobs 6 cells apart on x: the box is 15 < 2m long, so no cut is admissible.
        let g = grid([15, 4, 4], |i, _, _| !(3..12).contains(&i));
        assert_eq!(
            run(&g, AmrOptions::default()),
            Some(Cluster::Box(CellBox::new([0; 3], [15, 4, 4])))
        );
        // With m = 2 the hole is cut.
        let c = run(
            &g,
            AmrOptions {
                min_extent: 2,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(
            c.boxes(),
            vec![
                CellBox::new([0; 3], [3, 4, 4]),
                CellBox::new([12, 0, 0], [15, 4, 4])
            ]
        );
    }

    #[test]
    fn bisection_when_no_hole_or_inflection() {
        // A diagonal line: signatures all 1, no holes, flat Laplacian.
        let g = grid([32, 32, 32], |i, j, k| i == j && j == k);
        let c = run(
            &g,
            AmrOptions {
                min_extent: 8,
                ..Default::default()
            },
        )
        .unwrap();
        let Cluster::Cut {
            axis, pos, kind, ..
        } = &c
        else {
            panic!()
        };
        assert_eq!((*axis, *pos, *kind), (0, 16, CutKind::Bisect));
        // Every tag is covered exactly once.
        let boxes = c.boxes();
        for t in 0..32 {
            assert_eq!(boxes.iter().filter(|b| b.contains([t, t, t])).count(), 1);
        }
    }

    proptest::proptest! {
        /// Any tag pattern: the accepted boxes are disjoint, cover every tag, hold no
        /// empty plane at their ends (they were shrunk), and every cut respects m.
        #[test]
        fn clustering_covers_every_tag_once(
            dims in (1u32..24, 1u32..24, 1u32..12),
            density in 0.0f64..0.6,
            seed in 0u64..1_000_000,
            m in 1u32..6,
            eff in 0.3f32..1.0,
        ) {
            let mut st = seed;
            let g = grid([dims.0, dims.1, dims.2], |_, _, _| {
                st = st.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((st >> 33) as f64 / (1u64 << 31) as f64) < density
            });
            let opts = AmrOptions { efficiency: eff, min_extent: m };
            let Some(c) = run(&g, opts) else {
                proptest::prop_assert!(g.tags.iter().all(|t| !t));
                return Ok(());
            };
            let boxes = c.boxes();
            for (i, a) in boxes.iter().enumerate() {
                for b in &boxes[i + 1..] {
                    proptest::prop_assert!(!a.intersects(b), "{:?} overlaps {:?}", a, b);
                }
                let sig = g.signatures(a);
                for s in &sig {
                    proptest::prop_assert!(s[0] > 0 && s[s.len() - 1] > 0, "box {:?} not shrunk", a);
                }
            }
            let mut n = 0;
            for k in 0..dims.2 {
                for j in 0..dims.1 {
                    for i in 0..dims.0 {
                        let t = g.tags[(i + dims.0 * (j + dims.1 * k)) as usize];
                        let hits = boxes.iter().filter(|b| b.contains([i, j, k])).count();
                        if t {
                            proptest::prop_assert_eq!(hits, 1);
                            n += 1;
                        }
                    }
                }
            }
            proptest::prop_assert!(n > 0);
            fn cuts_respect_m(c: &Cluster, m: u32, lo: [u32; 3], hi: [u32; 3]) -> bool {
                match c {
                    Cluster::Box(_) => true,
                    Cluster::Cut { axis, pos, low, high, .. } => {
                        let a = *axis as usize;
                        let ok = *pos >= lo[a] + m && *pos + m <= hi[a];
                        let (mut lh, mut hl) = (hi, lo);
                        lh[a] = *pos;
                        hl[a] = *pos;
                        ok && cuts_respect_m(low, m, lo, lh) && cuts_respect_m(high, m, hl, hi)
                    }
                }
            }
            proptest::prop_assert!(cuts_respect_m(&c, m, [0; 3], [dims.0, dims.1, dims.2]));
        }
    }
}
