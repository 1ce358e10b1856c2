//! The octree baseline (SPEC §4.2): blocks of `s³` cells, only relevant ones inserted,
//! merged upward where the relevant leaves cover at least `r_thres` of a node.
//!
//! The octree is emitted as a kD tree: each node becomes three nested cuts at its centre
//! planes (x, then y, then z), which is a valid octant order for any eye.

use super::brick::{BrickTree, CellBox, Node};
use super::error::{Error, Result};
use super::pyramid::Pyramid;
use super::relevance::Relevance;
use super::volume::Volume;

/// Octree parameters.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct OctreeOptions {
    /// Leaf block edge in cells (a power of two).
    pub leaf_size: u32,
    /// Merge a node of leaves when they cover at least this fraction of it (1: only full).
    pub merge_ratio: f32,
}

impl Default for OctreeOptions {
    fn default() -> Self {
        OctreeOptions {
            leaf_size: 16,
            merge_ratio: 1.0,
        }
    }
}

/// Builds the octree bricks for a colormap's relevance.
pub fn build(
    pyramid: &Pyramid,
    volume: &Volume,
    relevance: &Relevance,
    opts: OctreeOptions,
) -> Result<BrickTree> {
    let s = opts.leaf_size;
    if s == 0 || !s.is_power_of_two() {
        return Err(Error::invalid(
            "leaf size",
            format!("{s}; must be a power of two"),
        ));
    }
    if !(0.0..=1.0).contains(&opts.merge_ratio) {
        return Err(Error::invalid(
            "merge ratio",
            format!("{}; must lie in 0..=1", opts.merge_ratio),
        ));
    }
    let finest = pyramid.finest();
    let cells = finest.dims;
    let blocks: [u32; 3] = cells.map(|n| n.div_ceil(s));
    let occupied = block_relevance(pyramid, volume, relevance, s, blocks);
    let side = blocks
        .iter()
        .copied()
        .max()
        .unwrap_or(1)
        .next_power_of_two();
    let mut b = Builder {
        tree: BrickTree {
            levels: 1,
            ..Default::default()
        },
        occupied,
        blocks,
        cells,
        s,
        ratio: opts.merge_ratio as f64,
    };
    let root = b.node([0; 3], side);
    b.tree.root = root.map(|r| b.finish(r));
    Ok(b.tree)
}

/// Whether each block holds a relevant finest cell, gathered from the coarsest pyramid
/// level whose cells tile the blocks exactly (scale dividing `s` on every axis).
fn block_relevance(
    pyramid: &Pyramid,
    volume: &Volume,
    relevance: &Relevance,
    s: u32,
    blocks: [u32; 3],
) -> Vec<bool> {
    let li = pyramid
        .levels
        .iter()
        .position(|l| l.scale.iter().all(|&f| s.is_multiple_of(f)))
        .unwrap_or(pyramid.levels.len() - 1);
    let level = &pyramid.levels[li];
    let tags = relevance.all(pyramid, volume, li);
    if level.dims == blocks {
        return tags;
    }
    let per: [u32; 3] = level.scale.map(|f| s / f);
    let mut occ = vec![false; (blocks[0] * blocks[1] * blocks[2]) as usize];
    let d = level.dims;
    for k in 0..d[2] {
        for j in 0..d[1] {
            let row = level.index(0, j, k);
            let brow = ((j / per[1]) * blocks[0] + (k / per[2]) * blocks[0] * blocks[1]) as usize;
            for (c, chunk) in tags[row..row + d[0] as usize]
                .chunks(per[0] as usize)
                .enumerate()
            {
                if chunk.iter().any(|&t| t) {
                    occ[brow + c] = true;
                }
            }
        }
    }
    occ
}

/// A subtree while building: a leaf box not yet emitted, or an emitted node.
enum Part {
    Leaf(CellBox),
    Inner(u32),
}

struct Builder {
    tree: BrickTree,
    occupied: Vec<bool>,
    blocks: [u32; 3],
    cells: [u32; 3],
    s: u32,
    ratio: f64,
}

impl Builder {
    /// The cell box of a block-space cube, clipped to the domain.
    fn cell_box(&self, lo: [u32; 3], side: u32) -> CellBox {
        CellBox::new(
            [0, 1, 2].map(|a| (lo[a] * self.s).min(self.cells[a])),
            [0, 1, 2].map(|a| ((lo[a] + side) * self.s).min(self.cells[a])),
        )
    }

    fn node(&mut self, lo: [u32; 3], side: u32) -> Option<Part> {
        if (0..3).any(|a| lo[a] >= self.blocks[a]) {
            return None;
        }
        if side == 1 {
            let i = (lo[0] + self.blocks[0] * (lo[1] + self.blocks[1] * lo[2])) as usize;
            return self.occupied[i].then(|| Part::Leaf(self.cell_box(lo, 1)));
        }
        let h = side / 2;
        let mut children: Vec<(u8, Part)> = Vec::new();
        for oct in 0..8u8 {
            let clo = [0, 1, 2].map(|a| lo[a] + if oct >> a & 1 == 1 { h } else { 0 });
            if let Some(p) = self.node(clo, h) {
                children.push((oct, p));
            }
        }
        if children.is_empty() {
            return None;
        }
        let own = self.cell_box(lo, side);
        if children.iter().all(|(_, p)| matches!(p, Part::Leaf(_))) {
            let covered: u64 = children
                .iter()
                .map(|(_, p)| match p {
                    Part::Leaf(b) => b.volume(),
                    Part::Inner(_) => 0,
                })
                .sum();
            if covered as f64 >= self.ratio * own.volume() as f64 {
                return Some(Part::Leaf(own));
            }
        }
        // Three nested centre cuts: x splits the octants by bit 0, y by bit 1, z by bit 2.
        let centre = [0, 1, 2].map(|a| ((lo[a] + h) * self.s).min(self.cells[a]));
        let mut slots: Vec<Option<u32>> = vec![None; 8];
        for (oct, p) in children {
            slots[oct as usize] = Some(self.finish(p));
        }
        let mut cut = |axis: u8, low: Option<u32>, high: Option<u32>| match (low, high) {
            (Some(low), Some(high)) => Some(self.tree.push(Node::Cut {
                axis,
                pos: centre[axis as usize],
                low,
                high,
            })),
            (a, b) => a.or(b),
        };
        let mut zs = [None; 4];
        for (yx, z) in zs.iter_mut().enumerate() {
            *z = cut(2, slots[yx], slots[yx + 4]);
        }
        let ys = [cut(1, zs[0], zs[2]), cut(1, zs[1], zs[3])];
        cut(0, ys[0], ys[1]).map(Part::Inner)
    }

    fn finish(&mut self, p: Part) -> u32 {
        match p {
            Part::Leaf(b) => self.tree.push_leaf(b),
            Part::Inner(n) => n,
        }
    }
}
