//! The standard strategy (SPEC §4.3): the whole volume, halved along its longest axis
//! until every brick fits the device's largest 3D extent and the memory budget.

use super::brick::{BrickTree, CellBox, Node};

/// Bricks covering all `cells`, none over `max_extent` samples per axis nor
/// `budget_bytes` at `texel_bytes` per texel.
pub fn build(
    cells: [u32; 3],
    max_extent: u32,
    budget_bytes: Option<u64>,
    texel_bytes: u32,
) -> BrickTree {
    let mut tree = BrickTree {
        levels: 1,
        ..Default::default()
    };
    let fits = |b: &CellBox| {
        let s = b.sample_size();
        let bytes = s.iter().map(|&n| n as u64).product::<u64>() * texel_bytes as u64;
        s.iter().all(|&n| n <= max_extent.max(2)) && budget_bytes.is_none_or(|m| bytes <= m)
    };
    fn split(tree: &mut BrickTree, b: CellBox, fits: &dyn Fn(&CellBox) -> bool) -> u32 {
        let size = b.size();
        let axis = (0..3)
            .max_by_key(|&a| (size[a], std::cmp::Reverse(a)))
            .unwrap_or(0);
        if fits(&b) || size[axis] < 2 {
            return tree.push_leaf(b);
        }
        let pos = b.lo[axis] + size[axis] / 2;
        let (mut lo, mut hi) = (b, b);
        lo.hi[axis] = pos;
        hi.lo[axis] = pos;
        let low = split(tree, lo, fits);
        let high = split(tree, hi, fits);
        tree.push(Node::Cut {
            axis: axis as u8,
            pos,
            low,
            high,
        })
    }
    tree.root = Some(split(&mut tree, CellBox::new([0; 3], cells), &fits));
    tree
}
