//! Face-sharing pair merges across kD cuts: the second half of the cost post-pass
//! ("then any face-sharing pair whose union keeps the tree valid", issue 10).
//!
//! The rule: at a cut `(a, p)` with sides `L` and `H`, a brick `X` of `L` and a brick `Y`
//! of `H` become one brick `X ∪ Y` when
//! - `X ∪ Y` is exactly a box (they share a full face on the plane `a = p`),
//! - the model's cost of the union is below that of the two bricks, and
//! - `X` and `Y` can be made kD siblings by rotations that keep every plane separating
//!   what it separated before:
//!   `Cut(a,p, Cut(b,q, L1, L2), H) = Cut(b,q, L1, Cut(a,p, L2, H))` when `H` lies wholly on
//!   `L2`'s side of `b = q` (and mirrored for `L1`, and inside `H` with `X` in place of
//!   `H`). So `X` is found by walking `L` down the side that holds `H`'s bounding box, then
//!   `Y` by walking `H` down the side that holds `X`; both orders (from `L`, from `H`) are
//!   tried. A cut whose plane the guide box straddles ends the walk: no merge there.
//!
//! Nests only group one level's refinement and order nothing (the traversal passes
//! through them), so the walk goes through a nest and the rotated result drops it.
//! Each merge removes one brick, so retrying at a cut until nothing merges ends.

use std::sync::Arc;

use super::Sub;
use crate::core::brick::CellBox;
use crate::core::cost::BoxCost;

/// Merges face-sharing pairs bottom-up while the cost falls; counts merges in `merges`.
pub(super) fn merge_pairs(s: &Arc<Sub>, w: &BoxCost, merges: &mut u32) -> Arc<Sub> {
    match &**s {
        Sub::Leaf(_) => s.clone(),
        Sub::Nest {
            region,
            level,
            key,
            child,
        } => {
            let c = merge_pairs(child, w, merges);
            if Arc::ptr_eq(&c, child) {
                s.clone()
            } else if matches!(*c, Sub::Leaf(_)) {
                c
            } else {
                Arc::new(Sub::Nest {
                    region: *region,
                    level: *level,
                    key: *key,
                    child: c,
                })
            }
        }
        Sub::Cut {
            axis,
            pos,
            low,
            high,
        } => {
            let l = merge_pairs(low, w, merges);
            let h = merge_pairs(high, w, merges);
            let mut node = if Arc::ptr_eq(&l, low) && Arc::ptr_eq(&h, high) {
                s.clone()
            } else {
                cut(*axis, *pos, l, h)
            };
            while let Sub::Cut { low, high, .. } = &*node {
                match join(low, high, w) {
                    Some(n) => {
                        *merges += 1;
                        node = n;
                    }
                    None => break,
                }
            }
            node
        }
    }
}

fn cut(axis: u8, pos: u32, low: Arc<Sub>, high: Arc<Sub>) -> Arc<Sub> {
    Arc::new(Sub::Cut {
        axis,
        pos,
        low,
        high,
    })
}

/// The cut of `low` and `high` with one pair merged, rotated so that the pair were
/// siblings; `None` when no pair qualifies.
fn join(low: &Arc<Sub>, high: &Arc<Sub>, w: &BoxCost) -> Option<Arc<Sub>> {
    let hb = bounds(high);
    if let Some(n) = descend(low, &hb, &mut |x| descend(high, x, &mut |y| union(x, y, w))) {
        return Some(n);
    }
    let lb = bounds(low);
    descend(high, &lb, &mut |y| descend(low, y, &mut |x| union(x, y, w)))
}

/// Walks `s` down the side of each cut that holds `guide` and replaces the leaf reached
/// by `at(leaf)`, keeping the cuts passed (the rotation of the module docs).
fn descend(
    s: &Arc<Sub>,
    guide: &CellBox,
    at: &mut dyn FnMut(&CellBox) -> Option<Arc<Sub>>,
) -> Option<Arc<Sub>> {
    match &**s {
        Sub::Leaf(b) => at(b),
        Sub::Nest { child, .. } => descend(child, guide, at),
        Sub::Cut {
            axis,
            pos,
            low,
            high,
        } => {
            let a = *axis as usize;
            if guide.hi[a] <= *pos {
                Some(cut(*axis, *pos, descend(low, guide, at)?, high.clone()))
            } else if guide.lo[a] >= *pos {
                Some(cut(*axis, *pos, low.clone(), descend(high, guide, at)?))
            } else {
                None
            }
        }
    }
}

/// `x ∪ y` as one leaf when it is exactly a box and costs less than the two.
fn union(x: &CellBox, y: &CellBox, w: &BoxCost) -> Option<Arc<Sub>> {
    let u = exact_union(x, y)?;
    (w.of(&u) < w.of(x) + w.of(y)).then(|| Arc::new(Sub::Leaf(u)))
}

/// The union of two boxes when it is a box: equal on two axes, touching on the third.
pub(super) fn exact_union(x: &CellBox, y: &CellBox) -> Option<CellBox> {
    (0..3).find_map(|k| {
        let others = (0..3)
            .filter(|&o| o != k)
            .all(|o| x.lo[o] == y.lo[o] && x.hi[o] == y.hi[o]);
        let touch = x.hi[k] == y.lo[k] || y.hi[k] == x.lo[k];
        (others && touch).then(|| {
            let mut lo = x.lo;
            let mut hi = x.hi;
            lo[k] = x.lo[k].min(y.lo[k]);
            hi[k] = x.hi[k].max(y.hi[k]);
            CellBox::new(lo, hi)
        })
    })
}

/// The bounding box of a subtree's bricks.
fn bounds(s: &Sub) -> CellBox {
    match s {
        Sub::Leaf(b) => *b,
        Sub::Nest { child, .. } => bounds(child),
        Sub::Cut { low, high, .. } => {
            let (l, h) = (bounds(low), bounds(high));
            CellBox::new(
                [0, 1, 2].map(|a| l.lo[a].min(h.lo[a])),
                [0, 1, 2].map(|a| l.hi[a].max(h.hi[a])),
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::test_rng::Lcg;

    fn leaf(lo: [u32; 3], hi: [u32; 3]) -> Arc<Sub> {
        Arc::new(Sub::Leaf(CellBox::new(lo, hi)))
    }

    fn leaves(s: &Sub, out: &mut Vec<CellBox>) {
        match s {
            Sub::Leaf(b) => out.push(*b),
            Sub::Nest { child, .. } => leaves(child, out),
            Sub::Cut { low, high, .. } => {
                leaves(low, out);
                leaves(high, out);
            }
        }
    }

    /// Every cut separates its sides: the invariant that makes the order back to front.
    fn valid(s: &Sub) -> bool {
        match s {
            Sub::Leaf(_) => true,
            Sub::Nest { child, .. } => valid(child),
            Sub::Cut {
                axis,
                pos,
                low,
                high,
            } => {
                let a = *axis as usize;
                bounds(low).hi[a] <= *pos && bounds(high).lo[a] >= *pos && valid(low) && valid(high)
            }
        }
    }

    const W: BoxCost = BoxCost {
        per_brick: 10.0,
        per_width: 1.0,
        per_cell: 1.0,
        per_area: 0.0,
    };

    #[test]
    fn pair_across_a_cut_merges_after_a_rotation() {
        // x = 4 splits {A, B} from C; B and C share the face x = 4, y 4..8, but are not
        // siblings: y = 4 splits A from B (A is narrower, so A ∪ B is no box).
        let a = leaf([0, 0, 0], [3, 4, 1]);
        let b = leaf([0, 4, 0], [4, 8, 1]);
        let c = leaf([4, 4, 0], [8, 8, 1]);
        let t = cut(0, 4, cut(1, 4, a, b), c);
        let mut merges = 0;
        let m = merge_pairs(&t, &W, &mut merges);
        let mut got = Vec::new();
        leaves(&m, &mut got);
        assert_eq!(merges, 1);
        assert_eq!(
            got,
            vec![
                CellBox::new([0, 0, 0], [3, 4, 1]),
                CellBox::new([0, 4, 0], [8, 8, 1])
            ]
        );
        assert!(valid(&m));
    }

    #[test]
    fn pair_is_not_merged_when_a_plane_would_cut_the_union() {
        // C spans both sides of y = 4: no brick of {A, B} shares a full face with it
        // (and A ∪ B is no box).
        let a = leaf([0, 0, 0], [4, 4, 1]);
        let b = leaf([0, 4, 0], [3, 8, 1]);
        let c = leaf([4, 0, 0], [8, 8, 1]);
        let t = cut(0, 4, cut(1, 4, a, b), c);
        let mut merges = 0;
        let m = merge_pairs(&t, &W, &mut merges);
        assert_eq!(merges, 0);
        assert!(Arc::ptr_eq(&m, &t));
    }

    #[test]
    fn merges_chain_while_the_cost_falls_and_keep_cuts_valid() {
        // A 4×1 row of unit bricks, each split off in turn along x, under a y-cut with a
        // brick D above the first: the row merges bottom-up into one brick, D stays
        // (no full shared face with the row).
        let row: Vec<Arc<Sub>> = (0..4).map(|i| leaf([i, 0, 0], [i + 1, 1, 1])).collect();
        let t = cut(
            0,
            1,
            row[0].clone(),
            cut(
                0,
                2,
                row[1].clone(),
                cut(0, 3, row[2].clone(), row[3].clone()),
            ),
        );
        let t = cut(1, 1, t, leaf([0, 1, 0], [1, 2, 1]));
        let mut merges = 0;
        let m = merge_pairs(&t, &W, &mut merges);
        let mut got = Vec::new();
        leaves(&m, &mut got);
        assert!(valid(&m));
        assert!(got.contains(&CellBox::new([0, 0, 0], [4, 1, 1])), "{got:?}");
        assert_eq!(got.len(), 2);
        assert_eq!(merges, 3);
    }

    #[test]
    fn exact_union_needs_a_full_shared_face() {
        let x = CellBox::new([0, 0, 0], [2, 3, 4]);
        assert_eq!(
            exact_union(&x, &CellBox::new([0, 3, 0], [2, 5, 4])),
            Some(CellBox::new([0, 0, 0], [2, 5, 4]))
        );
        assert_eq!(exact_union(&x, &CellBox::new([0, 4, 0], [2, 5, 4])), None);
        assert_eq!(exact_union(&x, &CellBox::new([0, 3, 0], [2, 5, 3])), None);
    }

    /// A random kD tree over `b`: random cuts, some leaves dropped (empty space).
    fn random_tree(b: CellBox, depth: u32, r: &mut Lcg) -> Option<Arc<Sub>> {
        let mut next = || r.bits() as u32;
        let size = b.size();
        let a = (next() % 3) as usize;
        if depth == 0 || size[a] < 2 || next() % 5 == 0 {
            return (next() % 4 != 0).then(|| Arc::new(Sub::Leaf(b)));
        }
        let pos = b.lo[a] + 1 + next() % (size[a] - 1);
        let (mut lhi, mut hlo) = (b.hi, b.lo);
        lhi[a] = pos;
        hlo[a] = pos;
        let low = random_tree(CellBox::new(b.lo, lhi), depth - 1, r);
        let high = random_tree(CellBox::new(hlo, b.hi), depth - 1, r);
        match (low, high) {
            (Some(l), Some(h)) => Some(cut(a as u8, pos, l, h)),
            (l, h) => l.or(h),
        }
    }

    fn cells(boxes: &[CellBox]) -> Vec<[u32; 3]> {
        let mut out: Vec<[u32; 3]> = boxes
            .iter()
            .flat_map(|b| {
                (b.lo[2]..b.hi[2]).flat_map(move |z| {
                    (b.lo[1]..b.hi[1]).flat_map(move |y| (b.lo[0]..b.hi[0]).map(move |x| [x, y, z]))
                })
            })
            .collect();
        out.sort_unstable();
        out
    }

    #[test]
    fn random_trees_keep_their_cells_and_stay_valid() {
        let mut total = 0;
        for seed in 0..300u64 {
            let mut r = Lcg::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
            let Some(t) = random_tree(CellBox::new([0; 3], [8, 8, 4]), 6, &mut r) else {
                continue;
            };
            let mut before = Vec::new();
            leaves(&t, &mut before);
            let mut merges = 0;
            let m = merge_pairs(&t, &W, &mut merges);
            let mut after = Vec::new();
            leaves(&m, &mut after);
            assert!(valid(&m), "seed {seed}");
            assert_eq!(after.len() + merges as usize, before.len(), "seed {seed}");
            // Exact unions: the same cells, each in one brick (no duplicates).
            assert_eq!(cells(&after), cells(&before), "seed {seed}");
            total += merges;
        }
        assert!(total > 50, "random trees should offer merges: {total}");
    }
}
