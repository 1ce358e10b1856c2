//! The standard strategy (SPEC §4.3): the whole volume, halved along its longest axis
//! until every brick fits the device's largest 3D extent and the memory budget. The
//! same halving splits oversized bricks of the other strategies.

use super::brick::{BrickTree, CellBox, Node};

/// Whether a brick's samples fit `max_extent` per axis and `budget_bytes`.
#[derive(Clone, Copy, Debug)]
pub struct BrickLimit {
    pub max_extent: u32,
    pub budget_bytes: Option<u64>,
    pub texel_bytes: u32,
}

impl BrickLimit {
    /// True when `b` needs no splitting.
    pub fn fits(&self, b: &CellBox) -> bool {
        let s = b.sample_size();
        let bytes = s.iter().map(|&n| n as u64).product::<u64>() * self.texel_bytes as u64;
        s.iter().all(|&n| n <= self.max_extent.max(2))
            && self.budget_bytes.is_none_or(|m| bytes <= m)
    }
}

/// Bricks covering all `cells`, each within `limit`.
pub fn build(cells: [u32; 3], limit: BrickLimit) -> BrickTree {
    let mut tree = BrickTree {
        levels: 1,
        ..Default::default()
    };
    tree.root = Some(split(&mut tree, CellBox::new([0; 3], cells), &limit));
    tree
}

/// A subtree of halving cuts over `b` whose leaves fit `limit`.
fn split(tree: &mut BrickTree, b: CellBox, limit: &BrickLimit) -> u32 {
    let size = b.size();
    let axis = (0..3)
        .max_by_key(|&a| (size[a], std::cmp::Reverse(a)))
        .unwrap_or(0);
    if limit.fits(&b) || size[axis] < 2 {
        return tree.push_leaf(b);
    }
    let pos = b.lo[axis] + size[axis] / 2;
    let (mut lo, mut hi) = (b, b);
    lo.hi[axis] = pos;
    hi.lo[axis] = pos;
    let low = split(tree, lo, limit);
    let high = split(tree, hi, limit);
    tree.push(Node::Cut {
        axis: axis as u8,
        pos,
        low,
        high,
    })
}

/// Replaces every leaf whose brick exceeds `limit` by a subtree of halving cuts. Brick
/// indices of bricks that fit are kept.
pub fn split_oversized(tree: &mut BrickTree, limit: BrickLimit) {
    let leaves: Vec<(usize, u32)> = tree
        .nodes
        .iter()
        .enumerate()
        .filter_map(|(i, n)| match *n {
            Node::Leaf { brick } if !limit.fits(&tree.bricks[brick as usize].cells) => {
                Some((i, brick))
            }
            _ => None,
        })
        .collect();
    for (node, brick) in leaves {
        let cells = tree.bricks[brick as usize].cells;
        let sub = split(tree, cells, &limit);
        // The subtree's root takes over the old leaf's slot (its own slot stays behind,
        // unreferenced); the old brick goes.
        tree.nodes[node] = tree.nodes[sub as usize];
        remove_brick(tree, brick);
    }
}

/// Removes brick `b` (referenced by no leaf) by moving the last brick into its slot.
fn remove_brick(tree: &mut BrickTree, b: u32) {
    let last = (tree.bricks.len() - 1) as u32;
    tree.bricks.swap_remove(b as usize);
    if b != last {
        for n in &mut tree.nodes {
            if let Node::Leaf { brick } = n
                && *brick == last
            {
                *brick = b;
            }
        }
    }
}
