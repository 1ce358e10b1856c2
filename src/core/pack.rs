//! `AtlasLayout`: all brick textures packed into as few 3D atlases as fit the device.
//!
//! 3D next-fit-decreasing-height over several base extents (SPEC §5).

use super::brick::Brick;
use super::error::{Error, Result};

/// Inputs to packing.
#[derive(Clone, Copy, Debug)]
pub struct PackOptions {
    /// Largest atlas extent per axis (the device's `maxImageDimension3D`).
    pub max_extent: u32,
    /// Largest bytes of one atlas, if bounded.
    pub budget_bytes: Option<u64>,
    /// Round the atlas height up to a power of two.
    pub pow2: bool,
    /// Bytes per texel.
    pub texel_bytes: u32,
}

impl Default for PackOptions {
    fn default() -> Self {
        PackOptions {
            max_extent: 4096,
            budget_bytes: None,
            pow2: false,
            texel_bytes: 1,
        }
    }
}

/// Where one brick's samples lie.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Placement {
    /// Index into [`AtlasLayout::atlases`].
    pub atlas: u32,
    /// Texel offset of the brick's first sample.
    pub offset: [u32; 3],
}

/// The packed atlases and every brick's place in them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AtlasLayout {
    /// Extent (texels per axis) of each atlas.
    pub atlases: Vec<[u32; 3]>,
    /// One placement per brick, in brick order.
    pub placements: Vec<Placement>,
    /// Bytes per texel.
    pub texel_bytes: u32,
}

impl AtlasLayout {
    /// Texels of all atlases.
    pub fn texels(&self) -> u64 {
        self.atlases
            .iter()
            .map(|d| d.iter().map(|&n| n as u64).product::<u64>())
            .sum()
    }

    /// Bytes of all atlases.
    pub fn bytes(&self) -> u64 {
        self.texels() * self.texel_bytes as u64
    }

    /// Brick texels / atlas texels.
    pub fn occupancy(&self, bricks: &[Brick]) -> f64 {
        let used: u64 = bricks.iter().map(|b| sample_texels(b)).sum();
        if self.texels() == 0 {
            0.0
        } else {
            used as f64 / self.texels() as f64
        }
    }
}

fn sample_texels(b: &Brick) -> u64 {
    b.cells.sample_size().iter().map(|&n| n as u64).product()
}

/// Packs the bricks' sample boxes: 3D NFDH (height = z, rows along x stacked along y,
/// layers along z) for every power-of-two base `W × D` up to the maximum extent; the
/// smallest total wins. Atlas extents are trimmed to what is used (Vulkan does not need
/// powers of two); with `pow2` the height is rounded up to one. When no single atlas
/// fits the maximum extent or the budget, layers spill into further atlases.
pub fn pack(bricks: &[Brick], opts: PackOptions) -> Result<AtlasLayout> {
    let sizes: Vec<[u32; 3]> = bricks.iter().map(|b| b.cells.sample_size()).collect();
    let texel = opts.texel_bytes.max(1) as u64;
    if sizes.is_empty() {
        return Ok(AtlasLayout {
            texel_bytes: opts.texel_bytes,
            ..Default::default()
        });
    }
    let need: [u32; 3] = [0, 1, 2].map(|a| sizes.iter().map(|s| s[a]).max().unwrap_or(1));
    if let Some(a) = (0..3).find(|&a| need[a] > opts.max_extent) {
        return Err(Error::invalid(
            "atlas",
            format!(
                "a brick has {} samples on axis {a}, more than the maximum 3D extent {}",
                need[a], opts.max_extent
            ),
        ));
    }
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse((sizes[i][2], sizes[i][1], sizes[i][0])));
    let bases = |n: u32| {
        let mut v = Vec::new();
        let mut w = n.next_power_of_two();
        while w <= opts.max_extent {
            v.push(w);
            w *= 2;
        }
        if v.is_empty() {
            v.push(opts.max_extent);
        }
        v
    };
    let mut best: Option<AtlasLayout> = None;
    for &w in &bases(need[0]) {
        for &d in &bases(need[1]) {
            let mut hmax = opts.max_extent as u64;
            if let Some(budget) = opts.budget_bytes {
                hmax = hmax.min(budget / (w as u64 * d as u64 * texel));
            }
            if hmax < need[2] as u64 {
                continue;
            }
            let layout = nfdh(&sizes, &order, [w, d], hmax as u32, opts);
            let better = match &best {
                None => true,
                Some(b) => (layout.texels(), layout.atlases.len()) < (b.texels(), b.atlases.len()),
            };
            if better {
                best = Some(layout);
            }
        }
    }
    best.ok_or_else(|| {
        Error::invalid(
            "atlas",
            format!(
                "no atlas of at most {} texels per axis fits the memory budget of {} bytes",
                opts.max_extent,
                opts.budget_bytes.unwrap_or(0)
            ),
        )
    })
}

/// Next-fit decreasing height into atlases of base `w × d` and at most `hmax` layers.
fn nfdh(
    sizes: &[[u32; 3]],
    order: &[usize],
    [w, d]: [u32; 2],
    hmax: u32,
    opts: PackOptions,
) -> AtlasLayout {
    let mut placements = vec![
        Placement {
            atlas: 0,
            offset: [0; 3]
        };
        sizes.len()
    ];
    let mut atlases: Vec<[u32; 3]> = Vec::new();
    let (mut x, mut row_y, mut row_d, mut layer_z, mut layer_h) = (0u32, 0u32, 0u32, 0u32, 0u32);
    let mut used = [0u32; 3];
    let close = |used: &mut [u32; 3], atlases: &mut Vec<[u32; 3]>| {
        let mut h = used[2];
        if opts.pow2 {
            h = h.next_power_of_two().min(opts.max_extent.max(h));
        }
        atlases.push([used[0], used[1], h]);
        *used = [0; 3];
    };
    for &i in order {
        let [bw, bd, bh] = sizes[i];
        if x + bw > w {
            row_y += row_d;
            x = 0;
            row_d = 0;
        }
        if row_y + bd > d {
            layer_z += layer_h;
            row_y = 0;
            x = 0;
            row_d = 0;
            layer_h = 0;
        }
        if layer_z + bh > hmax {
            close(&mut used, &mut atlases);
            (x, row_y, row_d, layer_z, layer_h) = (0, 0, 0, 0, 0);
        }
        placements[i] = Placement {
            atlas: atlases.len() as u32,
            offset: [x, row_y, layer_z],
        };
        x += bw;
        row_d = row_d.max(bd);
        layer_h = layer_h.max(bh);
        used = [
            used[0].max(x),
            used[1].max(row_y + bd),
            used[2].max(layer_z + bh),
        ];
    }
    close(&mut used, &mut atlases);
    AtlasLayout {
        atlases,
        placements,
        texel_bytes: opts.texel_bytes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::brick::CellBox;

    fn random_bricks(n: usize, seed: u64, max: u32) -> Vec<Brick> {
        let mut s = seed;
        let mut next = |m: u32| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            1 + ((s >> 33) as u32 % m)
        };
        (0..n)
            .map(|_| Brick {
                cells: CellBox::new([0; 3], [next(max), next(max), next(max)]),
            })
            .collect()
    }

    pub(crate) fn check_layout(bricks: &[Brick], l: &AtlasLayout, max_extent: u32) {
        assert_eq!(l.placements.len(), bricks.len());
        for d in &l.atlases {
            assert!(d.iter().all(|&n| n <= max_extent), "{d:?}");
        }
        let boxes: Vec<(u32, [u32; 3], [u32; 3])> = bricks
            .iter()
            .zip(&l.placements)
            .map(|(b, p)| {
                let s = b.cells.sample_size();
                let hi = [0, 1, 2].map(|a| p.offset[a] + s[a]);
                let dims = l.atlases[p.atlas as usize];
                assert!(
                    (0..3).all(|a| hi[a] <= dims[a]),
                    "brick outside atlas {hi:?} {dims:?}"
                );
                (p.atlas, p.offset, hi)
            })
            .collect();
        for (i, a) in boxes.iter().enumerate() {
            for b in &boxes[i + 1..] {
                let overlap = a.0 == b.0 && (0..3).all(|k| a.1[k] < b.2[k] && b.1[k] < a.2[k]);
                assert!(!overlap, "{a:?} overlaps {b:?}");
            }
        }
    }

    #[test]
    fn regions_inside_and_disjoint() {
        for seed in 0..20 {
            let bricks = random_bricks(60, seed, 40);
            let l = pack(&bricks, PackOptions::default()).unwrap();
            check_layout(&bricks, &l, 4096);
            assert_eq!(l.atlases.len(), 1);
            assert!(l.occupancy(&bricks) > 0.3, "{}", l.occupancy(&bricks));
        }
    }

    #[test]
    fn spills_into_several_atlases_under_a_small_extent_or_budget() {
        let bricks = random_bricks(200, 3, 30);
        let l = pack(
            &bricks,
            PackOptions {
                max_extent: 64,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(l.atlases.len() > 1);
        check_layout(&bricks, &l, 64);
        let budget = 128 * 128 * 64;
        let l = pack(
            &bricks,
            PackOptions {
                budget_bytes: Some(budget),
                ..Default::default()
            },
        )
        .unwrap();
        assert!(l.atlases.len() > 1);
        assert!(
            l.atlases
                .iter()
                .all(|d| d.iter().map(|&n| n as u64).product::<u64>() <= budget)
        );
        check_layout(&bricks, &l, 4096);
        let l = pack(
            &bricks,
            PackOptions {
                pow2: true,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(l.atlases[0][2].is_power_of_two());
    }

    #[test]
    fn oversized_brick_is_an_error() {
        let bricks = vec![Brick {
            cells: CellBox::new([0; 3], [100, 2, 2]),
        }];
        assert!(
            pack(
                &bricks,
                PackOptions {
                    max_extent: 64,
                    ..Default::default()
                }
            )
            .is_err()
        );
    }
}
