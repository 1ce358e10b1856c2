//! Empty-space skipping: a coarse occupancy grid built from bricks, and the spans of a
//! ray that lie in occupied blocks.
//!
//! Bricks cover the cells a colormap makes visible; the grid marks every block of
//! `block³` cells that any brick touches (a conservative superset), and a 3D DDA walks a
//! ray through the blocks, merging consecutive occupied ones into spans. Outside the
//! spans the integrand is known to be empty, so the integrators do not sample there.

use glam::Vec3;

use crate::core::brick::{Brick, CellBox};
use crate::core::transfer::TransferFunction;
use crate::core::volume::Volume;

/// Which blocks of cells hold some brick.
#[derive(Clone, Debug)]
pub struct Occupancy {
    block: u32,
    /// Blocks per axis.
    dims: [u32; 3],
    occupied: Vec<bool>,
    /// Bricks it was built from.
    bricks: usize,
}

/// What skipping did for one ray: DDA steps taken and the length outside the spans.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SkipCount {
    /// Blocks the ray visited.
    pub blocks: u32,
    /// Length of the clipped ray that lies in empty blocks (skipped).
    pub skipped: f64,
}

impl Occupancy {
    /// The grid of `block³`-cell blocks over a volume with `cell_dims` cells, marking
    /// every block that a brick overlaps.
    pub fn from_bricks(bricks: &[Brick], cell_dims: [usize; 3], block: u32) -> Self {
        let block = block.max(1);
        let dims = cell_dims.map(|n| (n as u32).div_ceil(block).max(1));
        let mut occupied = vec![false; dims.iter().map(|&n| n as usize).product()];
        for b in bricks {
            let c = b.cells;
            if c.is_empty() {
                continue;
            }
            let lo = [0, 1, 2].map(|a| (c.lo[a] / block).min(dims[a] - 1));
            let hi = [0, 1, 2].map(|a| ((c.hi[a] - 1) / block).min(dims[a] - 1));
            for z in lo[2]..=hi[2] {
                for y in lo[1]..=hi[1] {
                    for x in lo[0]..=hi[0] {
                        let i = x + dims[0] * (y + dims[1] * z);
                        occupied[i as usize] = true;
                    }
                }
            }
        }
        Occupancy {
            block,
            dims,
            occupied,
            bricks: bricks.len(),
        }
    }

    /// Block edge in cells.
    pub fn block(&self) -> u32 {
        self.block
    }

    /// Number of bricks the grid was built from.
    pub fn brick_count(&self) -> usize {
        self.bricks
    }

    /// Fraction of blocks marked occupied.
    pub fn occupied_fraction(&self) -> f64 {
        let n = self.occupied.iter().filter(|&&o| o).count();
        n as f64 / self.occupied.len().max(1) as f64
    }

    #[inline]
    fn is_occupied(&self, b: [i32; 3]) -> bool {
        let [x, y, z] = b.map(|v| v as u32);
        self.occupied[(x + self.dims[0] * (y + self.dims[1] * z)) as usize]
    }

    /// Appends to `out` the spans of `[t0, t1]` where the ray `origin + t·dir` (sample
    /// coordinates, `dir` per unit of `t`) passes occupied blocks, merged and front to
    /// back. `[t0, t1]` must lie inside the volume.
    pub fn spans(
        &self,
        origin: Vec3,
        dir: Vec3,
        t0: f64,
        t1: f64,
        out: &mut Vec<(f64, f64)>,
    ) -> SkipCount {
        let mut count = SkipCount::default();
        if t1.is_nan() || t0.is_nan() || t1 <= t0 {
            return count;
        }
        let bs = self.block as f64;
        let o = [origin.x as f64, origin.y as f64, origin.z as f64].map(|x| x / bs);
        let d = [dir.x as f64, dir.y as f64, dir.z as f64].map(|x| x / bs);
        // Start in the block holding the midpoint of the first tiny step, so that a ray
        // entering exactly on a face starts in the right block.
        let ts = t0 + 1e-9 * (t1 - t0);
        let mut cell = [0usize, 1, 2].map(|a| {
            let p = o[a] + ts * d[a];
            (p.floor() as i32).clamp(0, self.dims[a] as i32 - 1)
        });
        let mut step = [0i32; 3];
        let mut t_max = [f64::INFINITY; 3];
        let mut t_delta = [f64::INFINITY; 3];
        for a in 0..3 {
            if d[a] > 0.0 {
                step[a] = 1;
                t_max[a] = (cell[a] as f64 + 1.0 - o[a]) / d[a];
                t_delta[a] = 1.0 / d[a];
            } else if d[a] < 0.0 {
                step[a] = -1;
                t_max[a] = (cell[a] as f64 - o[a]) / d[a];
                t_delta[a] = -1.0 / d[a];
            }
        }
        let mut t = t0;
        let first = out.len();
        loop {
            let axis = if t_max[0] < t_max[1] {
                if t_max[0] < t_max[2] { 0 } else { 2 }
            } else if t_max[1] < t_max[2] {
                1
            } else {
                2
            };
            let t_exit = t_max[axis].min(t1);
            count.blocks += 1;
            if t_exit > t {
                if self.is_occupied(cell) {
                    let n = out.len();
                    if n > first && out[n - 1].1 >= t {
                        out[n - 1].1 = t_exit;
                    } else {
                        out.push((t, t_exit));
                    }
                } else {
                    count.skipped += t_exit - t;
                }
            }
            if t_exit >= t1 {
                break;
            }
            t = t_exit;
            cell[axis] += step[axis];
            if cell[axis] < 0 || cell[axis] >= self.dims[axis] as i32 {
                count.skipped += t1 - t;
                break;
            }
            t_max[axis] += t_delta[axis];
        }
        count
    }
}

/// Bricks of a uniform block grid keeping every block whose value range the colormap
/// shows (`max_alpha > 0`): a stand-in for the AMR bricks when none are at hand.
pub fn relevant_blocks(volume: &Volume, tf: &TransferFunction, block: u32) -> Vec<Brick> {
    let block = block.max(1) as usize;
    let cd = volume.cell_dims();
    let nb = cd.map(|n| n.div_ceil(block));
    let mut out = Vec::new();
    for bz in 0..nb[2] {
        for by in 0..nb[1] {
            for bx in 0..nb[0] {
                let lo = [bx * block, by * block, bz * block];
                let hi = [0, 1, 2].map(|a| (lo[a] + block).min(cd[a]));
                let (mut vmin, mut vmax) = (f32::INFINITY, f32::NEG_INFINITY);
                // Samples lo ..= hi bound the cells lo .. hi.
                for k in lo[2]..=hi[2] {
                    for j in lo[1]..=hi[1] {
                        for i in lo[0]..=hi[0] {
                            let v = volume.value(i, j, k);
                            vmin = vmin.min(v);
                            vmax = vmax.max(v);
                        }
                    }
                }
                if tf.max_alpha(vmin, vmax) > 0.0 {
                    out.push(Brick {
                        cells: CellBox::new(lo.map(|x| x as u32), hi.map(|x| x as u32)),
                    });
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spans_cover_exactly_the_occupied_blocks() {
        // 16³ cells, blocks of 4: one brick in cells [4,8) on every axis.
        let bricks = [Brick {
            cells: CellBox::new([4, 4, 4], [8, 8, 8]),
        }];
        let occ = Occupancy::from_bricks(&bricks, [16, 16, 16], 4);
        assert!((occ.occupied_fraction() - 1.0 / 64.0).abs() < 1e-12);
        // Along x through y = z = 6: inside the brick for x in [4, 8].
        let mut out = Vec::new();
        let c = occ.spans(
            Vec3::new(0.0, 6.0, 6.0),
            Vec3::new(1.0, 0.0, 0.0),
            0.0,
            16.0,
            &mut out,
        );
        assert_eq!(out.len(), 1);
        assert!((out[0].0 - 4.0).abs() < 1e-9 && (out[0].1 - 8.0).abs() < 1e-9);
        assert!((c.skipped - 12.0).abs() < 1e-9, "{c:?}");
        assert_eq!(c.blocks, 4);
        // Backwards along a diagonal: still one merged span, front to back.
        out.clear();
        let d = Vec3::new(-1.0, -1.0, -1.0).normalize();
        let o = Vec3::splat(16.0);
        occ.spans(o, d, 0.0, 16.0 * 3f32.sqrt() as f64, &mut out);
        assert_eq!(out.len(), 1);
        let s3 = 3f64.sqrt();
        assert!((out[0].0 - 8.0 * s3).abs() < 1e-4 && (out[0].1 - 12.0 * s3).abs() < 1e-4);
        // A ray missing the brick gets no span.
        out.clear();
        occ.spans(Vec3::new(0.0, 1.0, 1.0), Vec3::X, 0.0, 16.0, &mut out);
        assert!(out.is_empty());
    }
}
