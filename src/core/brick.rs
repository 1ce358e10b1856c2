//! Boxes of cells, bricks, and the tree that orders them back to front.
//!
//! All three bricking strategies (AMR, octree, full) produce a [`BrickTree`]: cut nodes
//! (an axis-aligned plane, two children), nest nodes (a box refined at the next pyramid
//! level, one child) and leaves (one brick). Cut positions are in finest-cell
//! coordinates, so the tree is independent of the level it was built at.

/// A box of cells `[lo, hi)` in finest-cell coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
pub struct CellBox {
    pub lo: [u32; 3],
    pub hi: [u32; 3],
}

impl CellBox {
    /// The box `[lo, hi)`.
    pub fn new(lo: [u32; 3], hi: [u32; 3]) -> Self {
        CellBox { lo, hi }
    }

    /// Cells per axis.
    pub fn size(&self) -> [u32; 3] {
        [0, 1, 2].map(|a| self.hi[a].saturating_sub(self.lo[a]))
    }

    /// Number of cells.
    pub fn volume(&self) -> u64 {
        self.size().iter().map(|&n| n as u64).product()
    }

    /// True when the box holds no cell.
    pub fn is_empty(&self) -> bool {
        (0..3).any(|a| self.hi[a] <= self.lo[a])
    }

    /// True when cell `c` lies inside.
    pub fn contains(&self, c: [u32; 3]) -> bool {
        (0..3).all(|a| self.lo[a] <= c[a] && c[a] < self.hi[a])
    }

    /// True when the interiors overlap.
    pub fn intersects(&self, o: &CellBox) -> bool {
        (0..3).all(|a| self.lo[a] < o.hi[a] && o.lo[a] < self.hi[a])
    }

    /// Samples per axis of the brick texture (one more than cells: neighbours share a row).
    pub fn sample_size(&self) -> [u32; 3] {
        self.size().map(|n| n + 1)
    }
}

/// A brick: a box of cells whose texture holds samples `lo ..= hi`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Brick {
    pub cells: CellBox,
}

/// A node of the visibility tree.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Node {
    /// Brick `brick` of [`BrickTree::bricks`].
    Leaf { brick: u32 },
    /// The plane `axis = pos` (finest-cell coordinates); `low` lies below it.
    Cut {
        axis: u8,
        pos: u32,
        low: u32,
        high: u32,
    },
    /// `region`, refined at the next finer level into `child`.
    Nest { region: CellBox, child: u32 },
}

/// Bricks arranged in a tree that yields a back-to-front order for any eye.
#[derive(Clone, Debug, Default)]
pub struct BrickTree {
    pub nodes: Vec<Node>,
    pub root: Option<u32>,
    pub bricks: Vec<Brick>,
    /// Pyramid levels the hierarchy spans (1 for single-level strategies).
    pub levels: u32,
}

impl BrickTree {
    /// Appends a node and returns its index.
    pub fn push(&mut self, node: Node) -> u32 {
        self.nodes.push(node);
        (self.nodes.len() - 1) as u32
    }

    /// Appends a brick and a leaf for it; returns the leaf's node index.
    pub fn push_leaf(&mut self, cells: CellBox) -> u32 {
        self.bricks.push(Brick { cells });
        let brick = (self.bricks.len() - 1) as u32;
        self.push(Node::Leaf { brick })
    }

    /// Brick indices back to front for an eye at `eye` in finest-cell coordinates
    /// (world position divided by spacing): at each cut the child on the far side of the
    /// plane comes first. Correct for an eye inside the volume too.
    pub fn back_to_front(&self, eye: [f32; 3]) -> Vec<u32> {
        let mut order = Vec::with_capacity(self.bricks.len());
        let mut stack: Vec<u32> = self.root.into_iter().collect();
        while let Some(n) = stack.pop() {
            match self.nodes[n as usize] {
                Node::Leaf { brick } => order.push(brick),
                Node::Nest { child, .. } => stack.push(child),
                Node::Cut {
                    axis,
                    pos,
                    low,
                    high,
                } => {
                    // Pushed last is visited first: the far child.
                    if eye[axis as usize] < pos as f32 {
                        stack.push(low);
                        stack.push(high);
                    } else {
                        stack.push(high);
                        stack.push(low);
                    }
                }
            }
        }
        order
    }

    /// Brick indices back to front for an orthographic view along `dir` (from the eye
    /// into the scene).
    pub fn back_to_front_ortho(&self, dir: [f32; 3]) -> Vec<u32> {
        let far = dir.map(|d| {
            if d >= 0.0 {
                f32::NEG_INFINITY
            } else {
                f32::INFINITY
            }
        });
        self.back_to_front(far)
    }

    /// Total cells covered by bricks.
    pub fn covered_cells(&self) -> u64 {
        self.bricks.iter().map(|b| b.cells.volume()).sum()
    }
}
