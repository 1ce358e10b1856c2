//! `AtlasLayout`: all brick textures packed into as few 3D atlases as fit the device.
//!
//! 3D next-fit-decreasing-height over several base extents (SPEC §5).

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

use rayon::prelude::*;

use super::brick::Brick;
use super::error::{Error, Result};

/// Inputs to packing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PackOptions {
    /// Largest atlas extent per axis (the device's `maxImageDimension3D`).
    pub max_extent: u32,
    /// Largest bytes of one atlas, if bounded.
    pub budget_bytes: Option<u64>,
    /// Round the atlas height up to a power of two.
    pub pow2: bool,
    /// Bytes per texel.
    pub texel_bytes: u32,
    /// Ghost texels stored around each brick's samples on every side (0 or 1): one
    /// lets the shader take central differences at a brick's border
    /// ([`crate::core::shade`]). Texels outside the volume replicate its face samples.
    pub margin: u32,
}

impl Default for PackOptions {
    fn default() -> Self {
        PackOptions {
            max_extent: 4096,
            budget_bytes: None,
            pow2: false,
            texel_bytes: 1,
            margin: 0,
        }
    }
}

/// Where one brick's samples lie.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Placement {
    /// Index into [`AtlasLayout::atlases`].
    pub atlas: u32,
    /// Texel offset of the brick's box: its first ghost texel, which is its first
    /// sample when [`AtlasLayout::margin`] is 0.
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
    /// Ghost texels around each brick ([`PackOptions::margin`]).
    pub margin: u32,
}

impl AtlasLayout {
    /// Texels a brick occupies per axis: its samples plus the ghost margin on both sides.
    pub fn box_size(&self, b: &Brick) -> [u32; 3] {
        box_size(b, self.margin)
    }

    /// Texels of all atlases.
    pub fn texels(&self) -> u64 {
        texels(&self.atlases)
    }

    /// Bytes of all atlases.
    pub fn bytes(&self) -> u64 {
        self.texels() * self.texel_bytes as u64
    }

    /// Brick texels / atlas texels.
    pub fn occupancy(&self, bricks: &[Brick]) -> f64 {
        let used: u64 = bricks.iter().map(|b| box_texels(b, self.margin)).sum();
        if self.texels() == 0 {
            0.0
        } else {
            used as f64 / self.texels() as f64
        }
    }
}

/// A brick's samples plus `margin` ghost texels on each side, per axis.
fn box_size(b: &Brick, margin: u32) -> [u32; 3] {
    b.cells.sample_size().map(|n| n + 2 * margin)
}

fn box_texels(b: &Brick, margin: u32) -> u64 {
    box_size(b, margin).iter().map(|&n| n as u64).product()
}

/// Packs the bricks' sample boxes: 3D NFDH and skyline layers (height = z, rows along
/// x stacked along y, layers along z) for bases `W × D` of powers of two up to the
/// maximum extent and of the bricks' largest extents; the smallest total wins. Atlas
/// extents are trimmed to what is used (Vulkan does not need powers of two); with
/// `pow2` the height is rounded up to one. When no single atlas fits the maximum
/// extent or the budget, layers spill into further atlases.
pub fn pack(bricks: &[Brick], opts: PackOptions) -> Result<AtlasLayout> {
    pack_tries(bricks, opts, true).map(|(layout, _)| layout)
}

/// [`pack`] and the number of tries stopped early; with `prune` off, every try runs to
/// its end.
fn pack_tries(bricks: &[Brick], opts: PackOptions, prune: bool) -> Result<(AtlasLayout, usize)> {
    if opts.margin > 1 {
        return Err(Error::invalid(
            "atlas margin",
            format!("{} ghost texels; must be 0 or 1", opts.margin),
        ));
    }
    let sizes: Vec<[u32; 3]> = bricks.iter().map(|b| box_size(b, opts.margin)).collect();
    if sizes.is_empty() {
        let empty = AtlasLayout {
            texel_bytes: opts.texel_bytes,
            margin: opts.margin,
            ..Default::default()
        };
        return Ok((empty, 0));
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
    // Layers along each axis in turn (the packer layers along its third axis; bricks
    // are never rotated, only the roles of the atlas axes change), and z-layers once
    // more with rows along y (neurons' 817 bricks 85.2 → 87.6 % full; vessels' packing
    // 5.8 → 7.3 ms for no gain), over each one's candidate bases: all tries in parallel,
    // one flat list (nested parallel loops cost milliseconds in wake-ups on small
    // inputs); the smallest wins, the first of equals in (axis order, base) order.
    let perms = [[0usize, 1, 2], [0, 2, 1], [1, 2, 0], [1, 0, 2]];
    let shapes: Vec<Shape> = perms.iter().map(|perm| Shape::new(&sizes, *perm)).collect();
    let tries: Vec<(usize, [u32; 2], u32)> = shapes
        .iter()
        .enumerate()
        .flat_map(|(i, sh)| {
            bases_to_try(sh, opts)
                .into_iter()
                .map(move |(b, h)| (i, b, h))
        })
        .collect();
    // The first of two equally small layouts (associative, so the parallel reduction
    // keeps the sequential order's winner and holds a few layouts at a time).
    let first_smallest = |a: (usize, AtlasLayout), b: (usize, AtlasLayout)| {
        let key = |l: &AtlasLayout| (l.texels(), l.atlases.len());
        if key(&b.1) < key(&a.1) { b } else { a }
    };
    // Texels of the smallest layout finished so far: a try stops once what it has
    // placed already needs more (it cannot win, so the winner is the same).
    let smallest = AtomicU64::new(u64::MAX);
    let bound = Bound {
        smallest: &smallest,
        prune,
    };
    let stopped = AtomicUsize::new(0);
    let best = tries
        .par_iter()
        .flat_map_iter(|&(i, base, hmax)| {
            let sh = &shapes[i];
            let a = nfdh(&sh.sizes, &sh.order, base, hmax, opts, bound);
            let b = skyline_layers(&sh.sizes, &sh.order, base, hmax, opts, bound);
            stopped.fetch_add(
                a.is_none() as usize + b.is_none() as usize,
                Ordering::Relaxed,
            );
            [a, b].into_iter().flatten().map(move |l| (i, l))
        })
        .reduce_with(first_smallest);
    let best = best.map(|(i, mut l)| {
        let perm = perms[i];
        for p in &mut l.placements {
            let o = p.offset;
            for k in 0..3 {
                p.offset[perm[k]] = o[k];
            }
        }
        for a in &mut l.atlases {
            let d = *a;
            for k in 0..3 {
                a[perm[k]] = d[k];
            }
        }
        l
    });
    let best = best.ok_or_else(|| {
        Error::invalid(
            "atlas",
            format!(
                "no atlas of at most {} texels per axis fits the memory budget of {} bytes",
                opts.max_extent,
                opts.budget_bytes.unwrap_or(0)
            ),
        )
    })?;
    Ok((best, stopped.into_inner()))
}

/// The texels of the smallest layout any try has finished, shared by the tries.
/// With `prune` off no try stops early (the tests' reference).
#[derive(Clone, Copy)]
struct Bound<'a> {
    smallest: &'a AtomicU64,
    prune: bool,
}

impl Bound<'_> {
    /// True when a layout must end larger than one finished: its closed atlases hold
    /// `closed` texels, its open one spans `used`, and `rest` texels of bricks are still
    /// to go at height `z` or above. Atlases only grow, and the rest fills at most the
    /// open atlas's space above `z` or new atlases: at least `closed + used_x · used_y ·
    /// z + rest` texels.
    fn beaten(self, closed: u64, used: [u32; 3], z: u32, rest: u64) -> bool {
        let [x, y, h] = used.map(|n| n as u64);
        let least = closed + (x * y * h).max(x * y * z as u64 + rest);
        self.prune && least > self.smallest.load(Ordering::Relaxed)
    }

    /// Records a finished layout.
    fn finish(self, layout: AtlasLayout) -> Option<AtlasLayout> {
        self.smallest.fetch_min(layout.texels(), Ordering::Relaxed);
        Some(layout)
    }
}

/// The boxes with their axes permuted by `perm` (the packer layers along the third),
/// and their packing order: by decreasing height, then depth, then width.
struct Shape {
    sizes: Vec<[u32; 3]>,
    order: Vec<usize>,
}

impl Shape {
    fn new(sizes: &[[u32; 3]], perm: [usize; 3]) -> Self {
        let sizes: Vec<[u32; 3]> = sizes.iter().map(|s| perm.map(|a| s[a])).collect();
        let mut order: Vec<usize> = (0..sizes.len()).collect();
        order.sort_by_key(|&i| std::cmp::Reverse((sizes[i][2], sizes[i][1], sizes[i][0])));
        Shape { sizes, order }
    }
}

/// The bases `W × D` (with the most layers' height each allows) worth packing `shape`
/// onto; none when no base fits the budget.
fn bases_to_try(shape: &Shape, opts: PackOptions) -> Vec<([u32; 2], u32)> {
    let sizes = &shape.sizes;
    let texel = opts.texel_bytes.max(1) as u64;
    let need: [u32; 3] = [0, 1, 2].map(|a| sizes.iter().map(|s| s[a]).max().unwrap_or(1));
    let bases = |n: u32| {
        let mut v = Vec::new();
        if !n.is_power_of_two() && n <= opts.max_extent {
            v.push(n);
        }
        let mut w = n.next_power_of_two();
        while w <= opts.max_extent {
            v.push(w);
            // Guard: at max_extent >= 2^31 the doubling would wrap to 0 (endless loop).
            match w.checked_mul(2) {
                Some(next) => w = next,
                None => break,
            }
        }
        if v.is_empty() {
            v.push(opts.max_extent);
        }
        v
    };
    let total: u64 = sizes
        .iter()
        .map(|s| s.iter().map(|&n| n as u64).product::<u64>())
        .sum();
    let (wb, db) = (bases(need[0]), bases(need[1]));
    // Bases that are not square rarely win unless a brick forces them; and a base whose
    // one layer of the highest brick already holds 4× the bricks' texels cannot win
    // (trimming aside), so both are skipped to keep packing in milliseconds. The
    // smallest bases (the bricks' largest extents, exact and rounded up to a power of
    // two, in any pairing; exact ones only near the cube's side, or many small bricks
    // make hundreds of one-brick layers) are always tried, so some base is: on neurons'
    // bricks an exact extent by a power of two packs 86.3 % full against 84.9 % for
    // powers of two alone. A near-cubic atlas has side about ∛texels: other bases far
    // from it are skipped.
    let side = (total as f64).cbrt();
    let near = |x: u32| (x as f64) >= side / 4.0 && (x as f64) <= side * 4.0;
    let pow2 = |v: &[u32]| {
        v.iter()
            .copied()
            .find(|x| x.is_power_of_two())
            .unwrap_or(v[0])
    };
    let smallest = |v: &[u32], x: u32| x == pow2(v) || (x == v[0] && near(x));
    let mut tries = Vec::new();
    for &w in &wb {
        for &d in &db {
            let forced = smallest(&wb, w) && smallest(&db, d);
            if !forced && (d != w || !near(w) || w as u64 * d as u64 * need[2] as u64 > 4 * total) {
                continue;
            }
            let mut hmax = opts.max_extent as u64;
            if let Some(budget) = opts.budget_bytes {
                hmax = hmax.min(budget / (w as u64 * d as u64 * texel));
            }
            if hmax >= need[2] as u64 {
                tries.push(([w, d], hmax as u32));
            }
        }
    }
    tries
}

/// Bricks tried in a layer after the last one that fitted, before the layer is closed
/// (bounds the work per layer; the rest go to the next layer).
const LAYER_MISSES: usize = 48;

/// Layers by decreasing height, each filled as a 2D skyline (bottom-left) of the bricks'
/// `x × y` footprints: unlike NFDH's rows, a short brick sits on top of a shorter
/// neighbour's row, and bricks that miss one layer are tried again in the next. A layer
/// is as high as its first (highest) brick.
fn skyline_layers(
    sizes: &[[u32; 3]],
    order: &[usize],
    [w, d]: [u32; 2],
    hmax: u32,
    opts: PackOptions,
    bound: Bound,
) -> Option<AtlasLayout> {
    let mut placements = vec![
        Placement {
            atlas: 0,
            offset: [0; 3]
        };
        sizes.len()
    ];
    let mut atlases: Vec<[u32; 3]> = Vec::new();
    let mut used = [0u32; 3];
    let close = |used: &mut [u32; 3], atlases: &mut Vec<[u32; 3]>| {
        let mut h = used[2];
        if opts.pow2 {
            h = h.next_power_of_two().min(opts.max_extent.max(h));
        }
        atlases.push([used[0], used[1], h]);
        *used = [0; 3];
    };
    // The bricks still to place are `queue[start..]`, in order. A layer keeps its
    // misses, in order, in front of the part it never reached: the misses move (no more
    // than the layer tried), the untried tail stays, so a layer costs what it tries, not
    // the whole rest (vessels' thin atlases have hundreds of layers).
    let mut queue: Vec<usize> = order.to_vec();
    let mut start = 0;
    let mut rest_texels: u64 = sizes.iter().map(volume).sum();
    let mut z = 0u32;
    while let Some(&first) = queue.get(start) {
        let hl = sizes[first][2];
        if z + hl > hmax {
            close(&mut used, &mut atlases);
            z = 0;
        }
        if bound.beaten(texels(&atlases), used, z, rest_texels) {
            return None;
        }
        // Skyline: segment s covers x in [sky[s].0, sky[s+1].0) (the last up to w) at
        // depth sky[s].1.
        let mut sky: Vec<(u32, u32)> = vec![(0, 0)];
        let (mut kept, mut misses, mut n) = (0, 0, start);
        while n < queue.len() && misses <= LAYER_MISSES {
            let i = queue[n];
            n += 1;
            let [bw, bd, bh] = sizes[i];
            let Some((x, y)) = skyline_fit(&sky, w, d, bw, bd) else {
                // Compacted behind the read position: never over an untried brick.
                queue[start + kept] = i;
                kept += 1;
                misses += 1;
                continue;
            };
            misses = 0;
            rest_texels -= volume(&sizes[i]);
            skyline_raise(&mut sky, w, x, bw, y + bd);
            placements[i] = Placement {
                atlas: atlases.len() as u32,
                offset: [x, y, z],
            };
            used = [
                used[0].max(x + bw),
                used[1].max(y + bd),
                used[2].max(z + bh),
            ];
        }
        queue.copy_within(start..start + kept, n - kept);
        start = n - kept;
        z += hl;
    }
    close(&mut used, &mut atlases);
    bound.finish(AtlasLayout {
        atlases,
        placements,
        texel_bytes: opts.texel_bytes,
        margin: opts.margin,
    })
}

/// The lowest (then leftmost) place for a `bw × bd` footprint on the skyline.
fn skyline_fit(sky: &[(u32, u32)], w: u32, d: u32, bw: u32, bd: u32) -> Option<(u32, u32)> {
    let mut best: Option<(u32, u32)> = None; // (y, x)
    for s in 0..sky.len() {
        let x = sky[s].0;
        if x + bw > w {
            break;
        }
        let mut y = 0;
        for seg in &sky[s..] {
            if seg.0 >= x + bw {
                break;
            }
            y = y.max(seg.1);
        }
        if y + bd <= d && best.is_none_or(|b| (y, x) < b) {
            best = Some((y, x));
        }
    }
    best.map(|(y, x)| (x, y))
}

/// Raises the skyline over `[x, x + bw)` to depth `top`.
fn skyline_raise(sky: &mut Vec<(u32, u32)>, w: u32, x: u32, bw: u32, top: u32) {
    let end = x + bw;
    // Depth of the skyline just right of `end`, to restore after the raised segment.
    let after = sky
        .iter()
        .take_while(|s| s.0 <= end)
        .last()
        .map_or(0, |s| s.1);
    sky.retain(|s| s.0 < x || s.0 > end);
    let at = sky.iter().position(|s| s.0 > x).unwrap_or(sky.len());
    if end < w && sky.get(at).is_none_or(|s| s.0 != end) {
        sky.insert(at, (end, after));
    }
    sky.insert(at, (x, top));
    sky.dedup_by(|b, a| a.1 == b.1);
}

/// Next-fit decreasing height into atlases of base `w × d` and at most `hmax` layers.
fn nfdh(
    sizes: &[[u32; 3]],
    order: &[usize],
    [w, d]: [u32; 2],
    hmax: u32,
    opts: PackOptions,
    bound: Bound,
) -> Option<AtlasLayout> {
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
    let mut rest_texels: u64 = sizes.iter().map(volume).sum();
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
            if bound.beaten(texels(&atlases), used, layer_z, rest_texels) {
                return None;
            }
        }
        if layer_z + bh > hmax {
            close(&mut used, &mut atlases);
            (x, row_y, row_d, layer_z, layer_h) = (0, 0, 0, 0, 0);
        }
        placements[i] = Placement {
            atlas: atlases.len() as u32,
            offset: [x, row_y, layer_z],
        };
        rest_texels -= volume(&sizes[i]);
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
    bound.finish(AtlasLayout {
        atlases,
        placements,
        texel_bytes: opts.texel_bytes,
        margin: opts.margin,
    })
}

/// Texels of a box of `size`.
fn volume(size: &[u32; 3]) -> u64 {
    size.iter().map(|&n| n as u64).product()
}

/// Texels of `atlases`.
fn texels(atlases: &[[u32; 3]]) -> u64 {
    atlases.iter().map(volume).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::brick::CellBox;

    fn random_bricks(n: usize, seed: u64, max: u32) -> Vec<Brick> {
        let mut rng = crate::core::test_rng::Lcg::new(seed);
        let mut next = |m: u32| 1 + (rng.bits() as u32 % m);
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
                let s = l.box_size(b);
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

    /// Device limits that are not powers of two, with bricks reaching them: the exact
    /// extents are the only bases (no power of two fits), and layouts stay valid.
    #[test]
    fn limits_that_are_not_powers_of_two_pack_at_the_exact_extents() {
        for (max, brick) in [(2000u32, 1499u32), (100, 99), (3, 2)] {
            let mut bricks = random_bricks(30, u64::from(max), brick.min(20));
            bricks.push(Brick {
                cells: CellBox::new([0; 3], [brick; 3]),
            });
            let opts = PackOptions {
                max_extent: max,
                ..Default::default()
            };
            let l = pack(&bricks, opts).unwrap();
            check_layout(&bricks, &l, max);
        }
    }

    #[test]
    fn skyline_layers_are_disjoint_for_every_base() {
        for seed in 0..12 {
            let bricks = random_bricks(80, 100 + seed, 24);
            let sizes: Vec<[u32; 3]> = bricks.iter().map(|b| b.cells.sample_size()).collect();
            let mut order: Vec<usize> = (0..sizes.len()).collect();
            order.sort_by_key(|&i| std::cmp::Reverse((sizes[i][2], sizes[i][1], sizes[i][0])));
            for (w, d, h) in [(32, 32, 4096), (64, 32, 4096), (25, 40, 60)] {
                let smallest = AtomicU64::new(u64::MAX);
                let bound = Bound {
                    smallest: &smallest,
                    prune: true,
                };
                let l = skyline_layers(&sizes, &order, [w, d], h, PackOptions::default(), bound)
                    .expect("the first try is never beaten");
                check_layout(&bricks, &l, 4096);
                assert!(
                    l.atlases
                        .iter()
                        .all(|a| a[0] <= w && a[1] <= d && a[2] <= h)
                );
                if h == 60 {
                    assert!(l.atlases.len() > 1, "seed {seed}: expected a spill");
                }
            }
        }
    }

    /// Stopping the tries that cannot win changes nothing: the same layout as trying
    /// every base to the end, on random bricks, budgets and margins.
    #[test]
    fn pruned_tries_give_the_exhaustive_layout() {
        let mut stopped = 0;
        for seed in 0..40 {
            let bricks = random_bricks(20 + 10 * seed as usize, 500 + seed, 8 + seed as u32);
            let opts = PackOptions {
                budget_bytes: (seed % 3 == 1).then_some(40_000 + 3_000 * seed),
                pow2: seed % 4 == 2,
                margin: (seed % 2) as u32,
                ..Default::default()
            };
            let pruned = pack_tries(&bricks, opts, true);
            let full = pack_tries(&bricks, opts, false);
            match (pruned, full) {
                (Ok((a, n)), Ok((b, none))) => {
                    assert_eq!(a, b, "seed {seed}");
                    assert_eq!(none, 0);
                    stopped += n;
                }
                (Err(_), Err(_)) => {}
                (a, b) => panic!("seed {seed}: {a:?} against {b:?}"),
            }
        }
        assert!(stopped > 200, "only {stopped} tries stopped early");
    }

    #[test]
    fn skyline_beats_rows_on_mixed_footprints() {
        // Tall-and-deep bricks beside shallow ones: rows waste the depth the shallow
        // bricks leave, a skyline fills it.
        let mut bricks = Vec::new();
        for i in 0..40u32 {
            let (x, y) = if i % 4 == 0 { (15, 31) } else { (15, 7) };
            bricks.push(Brick {
                cells: CellBox::new([0; 3], [x, y, 15]),
            });
        }
        let l = pack(&bricks, PackOptions::default()).unwrap();
        check_layout(&bricks, &l, 4096);
        assert!(l.occupancy(&bricks) > 0.9, "{}", l.occupancy(&bricks));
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
    fn a_ghost_margin_grows_every_box_by_two_and_boxes_stay_disjoint() {
        let bricks = random_bricks(60, 7, 20);
        let plain = pack(&bricks, PackOptions::default()).unwrap();
        let opts = PackOptions {
            margin: 1,
            ..Default::default()
        };
        let l = pack(&bricks, opts).unwrap();
        assert_eq!(l.margin, 1);
        for b in &bricks {
            let (s, g) = (b.cells.sample_size(), l.box_size(b));
            assert!((0..3).all(|a| g[a] == s[a] + 2), "{s:?} {g:?}");
        }
        // check_layout uses the layout's box sizes, ghosts included.
        check_layout(&bricks, &l, 4096);
        assert!(l.texels() > plain.texels());
        assert!(pack(&bricks, PackOptions { margin: 2, ..opts }).is_err());
        // A layout with another margin is never reused: everything is packed afresh.
        let r = repack(&bricks, &plain, &bricks, opts, 0.0).unwrap();
        assert!(!r.incremental);
        assert_eq!(r.layout.margin, 1);
        assert_eq!(r.upload.len(), bricks.len());
        check_layout(&bricks, &r.layout, 4096);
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

/// A layout for a new set of bricks that keeps surviving bricks where they were.
#[derive(Clone, Debug)]
pub struct Repacked {
    pub layout: AtlasLayout,
    /// Bricks (indices into the new set) whose texels must be uploaded.
    pub upload: Vec<u32>,
    /// True when the previous atlases were kept (same extents): only `upload` changes.
    /// False when everything was packed afresh and must be uploaded.
    pub incremental: bool,
}

/// After a colormap change: bricks identical to a previous brick keep their atlas place;
/// new bricks go into the space the vanished bricks (and any unused top of an atlas)
/// left, first fit by decreasing volume with guillotine splits of the free boxes. When
/// a new brick fits nowhere, or occupancy would fall below `min_occupancy`, everything
/// is packed afresh.
pub fn repack(
    prev_bricks: &[Brick],
    prev: &AtlasLayout,
    bricks: &[Brick],
    opts: PackOptions,
    min_occupancy: f64,
) -> Result<Repacked> {
    use std::collections::HashMap;
    let fresh = || -> Result<Repacked> {
        Ok(Repacked {
            layout: pack(bricks, opts)?,
            upload: (0..bricks.len() as u32).collect(),
            incremental: false,
        })
    };
    if prev.atlases.is_empty() || prev.texel_bytes != opts.texel_bytes || prev.margin != opts.margin
    {
        return fresh();
    }
    let old: HashMap<_, usize> = prev_bricks
        .iter()
        .enumerate()
        .map(|(i, b)| (b.cells, i))
        .collect();
    let mut placements: Vec<Option<Placement>> = bricks
        .iter()
        .map(|b| old.get(&b.cells).map(|&i| prev.placements[i]))
        .collect();
    let survivors: std::collections::HashSet<usize> = bricks
        .iter()
        .filter_map(|b| old.get(&b.cells).copied())
        .collect();
    // Free boxes: vanished bricks, and the top of each atlas above its highest brick.
    let mut free: Vec<(u32, [u32; 3], [u32; 3])> = Vec::new(); // (atlas, offset, size)
    let mut top = vec![0u32; prev.atlases.len()];
    for (i, (b, p)) in prev_bricks.iter().zip(&prev.placements).enumerate() {
        let s = prev.box_size(b);
        top[p.atlas as usize] = top[p.atlas as usize].max(p.offset[2] + s[2]);
        if !survivors.contains(&i) {
            free.push((p.atlas, p.offset, s));
        }
    }
    for (a, dims) in prev.atlases.iter().enumerate() {
        if dims[2] > top[a] {
            free.push((
                a as u32,
                [0, 0, top[a]],
                [dims[0], dims[1], dims[2] - top[a]],
            ));
        }
    }
    let mut todo: Vec<usize> = (0..bricks.len())
        .filter(|&i| placements[i].is_none())
        .collect();
    todo.sort_by_key(|&i| std::cmp::Reverse(box_texels(&bricks[i], opts.margin)));
    for &i in &todo {
        let s = box_size(&bricks[i], opts.margin);
        let fit = free
            .iter()
            .enumerate()
            .filter(|(_, f)| (0..3).all(|a| f.2[a] >= s[a]))
            .min_by_key(|(_, f)| f.2.iter().map(|&n| n as u64).product::<u64>())
            .map(|(k, _)| k);
        let Some(k) = fit else {
            return fresh();
        };
        let (atlas, o, f) = free.swap_remove(k);
        placements[i] = Some(Placement { atlas, offset: o });
        // Guillotine: the rest of the row, the rest of the layer, the space above.
        for (off, size) in [
            ([o[0] + s[0], o[1], o[2]], [f[0] - s[0], s[1], s[2]]),
            ([o[0], o[1] + s[1], o[2]], [f[0], f[1] - s[1], s[2]]),
            ([o[0], o[1], o[2] + s[2]], [f[0], f[1], f[2] - s[2]]),
        ] {
            if size.iter().all(|&n| n > 0) {
                free.push((atlas, off, size));
            }
        }
    }
    let layout = AtlasLayout {
        atlases: prev.atlases.clone(),
        placements: placements
            .into_iter()
            .map(|p| {
                p.unwrap_or(Placement {
                    atlas: 0,
                    offset: [0; 3],
                })
            })
            .collect(),
        texel_bytes: opts.texel_bytes,
        margin: opts.margin,
    };
    if layout.occupancy(bricks) < min_occupancy {
        return fresh();
    }
    Ok(Repacked {
        layout,
        upload: todo.iter().map(|&i| i as u32).collect(),
        incremental: true,
    })
}

#[cfg(test)]
mod repack_tests {
    use super::tests::check_layout;
    use super::*;
    use crate::core::brick::CellBox;

    fn b(lo: [u32; 3], hi: [u32; 3]) -> Brick {
        Brick {
            cells: CellBox::new(lo, hi),
        }
    }

    #[test]
    fn survivors_keep_their_place_and_newcomers_fill_holes() {
        let prev: Vec<Brick> = (0..20)
            .map(|i| b([i * 10, 0, 0], [i * 10 + 8, 8, 8]))
            .collect();
        let layout = pack(&prev, PackOptions::default()).unwrap();
        // Drop every third brick, add smaller ones.
        let mut next: Vec<Brick> = prev
            .iter()
            .enumerate()
            .filter(|(i, _)| i % 3 != 0)
            .map(|(_, b)| *b)
            .collect();
        next.push(b([500, 0, 0], [505, 6, 7]));
        next.push(b([600, 0, 0], [604, 4, 4]));
        let r = repack(&prev, &layout, &next, PackOptions::default(), 0.0).unwrap();
        assert!(r.incremental);
        assert_eq!(r.upload.len(), 2);
        assert_eq!(r.layout.atlases, layout.atlases);
        for (i, nb) in next.iter().enumerate() {
            if let Some(j) = prev.iter().position(|p| p == nb) {
                assert_eq!(r.layout.placements[i], layout.placements[j]);
                assert!(!r.upload.contains(&(i as u32)));
            }
        }
        check_layout(&next, &r.layout, 4096);
        // A newcomer larger than any hole forces a fresh pack.
        next.push(b([700, 0, 0], [760, 60, 60]));
        let r = repack(&prev, &layout, &next, PackOptions::default(), 0.0).unwrap();
        assert!(!r.incremental);
        assert_eq!(r.upload.len(), next.len());
        check_layout(&next, &r.layout, 4096);
    }
}
