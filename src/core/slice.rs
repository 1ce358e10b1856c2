//! View-aligned slice polygons per brick (SPEC §7), made with a generated edge table.

/// One vertex of a slice polygon: world position (the volume's affine applied to the
/// voxel-space point, [`crate::core::world::world_point`]) and atlas texture coordinate
/// (normalised, at sample centres of the brick's atlas region).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SliceVertex {
    pub position: [f32; 3],
    pub texcoord: [f32; 3],
}

/// A run of consecutive triangles that sample the same atlas.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct DrawRange {
    pub atlas: u32,
    pub first_vertex: u32,
    pub vertex_count: u32,
}

/// Triangle-list slice geometry for one view, back to front.
#[derive(Clone, Debug, Default)]
pub struct SliceGeometry {
    pub vertices: Vec<SliceVertex>,
    pub draws: Vec<DrawRange>,
    /// Distinct slice planes that produced at least one polygon.
    pub slices: u32,
    /// Polygons emitted (each 3–6 vertices before triangulation).
    pub polygons: u32,
    /// Slice spacing in world units.
    pub spacing: f32,
}

use std::sync::LazyLock;

use glam::{DMat4, Vec3};
use rayon::prelude::*;

use super::brick::Brick;
use super::camera::Camera;
use super::pack::AtlasLayout;

/// Corner `c` of a unit cube: bit 0 → x, bit 1 → y, bit 2 → z.
pub fn corner(c: usize) -> [f32; 3] {
    [(c & 1) as f32, ((c >> 1) & 1) as f32, ((c >> 2) & 1) as f32]
}

/// The 12 cube edges as corner pairs.
pub const EDGES: [(u8, u8); 12] = {
    let mut e = [(0u8, 0u8); 12];
    let mut n = 0;
    let mut axis = 0;
    while axis < 3 {
        let mut c = 0u8;
        while c < 8 {
            if c & (1 << axis) == 0 {
                e[n] = (c, c | (1 << axis));
                n += 1;
            }
            c += 1;
        }
        axis += 1;
    }
    e
};

/// For each 8-bit corner mask (bit `c` set: corner `c` lies beyond the plane, away from
/// the eye), the intersected edges in polygon order, counter-clockwise seen from the
/// eye; empty for masks no plane can produce.
pub struct EdgeTable {
    pub edges: [[u8; 6]; 256],
    pub len: [u8; 256],
}

/// The edge table, generated once.
pub static EDGE_TABLE: LazyLock<EdgeTable> = LazyLock::new(generate_edge_table);

fn generate_edge_table() -> EdgeTable {
    let mut table = EdgeTable {
        edges: [[0; 6]; 256],
        len: [0; 256],
    };
    for mask in 1..255usize {
        let set = |c: u8| mask >> c & 1 == 1;
        let cut: Vec<usize> = (0..12)
            .filter(|&e| set(EDGES[e].0) != set(EDGES[e].1))
            .collect();
        if !(3..=6).contains(&cut.len()) {
            continue;
        }
        // Two cut edges are neighbours in the polygon when they lie on a common face:
        // for edges, that is sharing the fixed value of an axis neither runs along.
        let shares_face = |a: usize, b: usize| {
            let (ea, eb) = (EDGES[a], EDGES[b]);
            let (axa, axb) = (
                (ea.0 ^ ea.1).trailing_zeros(),
                (eb.0 ^ eb.1).trailing_zeros(),
            );
            (0..3u32).any(|k| k != axa && k != axb && (ea.0 >> k & 1) == (eb.0 >> k & 1))
                || (axa == axb
                    && (0..3u32)
                        .filter(|&k| k != axa)
                        .any(|k| (ea.0 >> k & 1) == (eb.0 >> k & 1)))
        };
        let mut cycle = vec![cut[0]];
        while cycle.len() < cut.len() {
            let cur = cycle[cycle.len() - 1];
            let next = cut
                .iter()
                .copied()
                .filter(|&e| !cycle.contains(&e) && shares_face(cur, e))
                .collect::<Vec<_>>();
            // A plane section meets each face in at most one segment: exactly one way on
            // (two at the start). Anything else is a mask no plane makes.
            let allowed = if cycle.len() == 1 { 2 } else { 1 };
            if next.len() != allowed && !(cycle.len() == 1 && next.len() == 1) {
                break;
            }
            cycle.push(next[0]);
        }
        if cycle.len() != cut.len() || !shares_face(cycle[0], cycle[cycle.len() - 1]) {
            continue;
        }
        // Orient: the far side's corners minus the near side's approximate the plane
        // normal n (pointing away from the eye); counter-clockwise seen from the eye
        // means the polygon's right-hand normal points towards −n.
        let centroid = |want: bool| {
            let cs: Vec<Vec3> = (0..8u8)
                .filter(|&c| set(c) == want)
                .map(|c| Vec3::from(corner(c as usize)))
                .collect();
            cs.iter().copied().sum::<Vec3>() / cs.len() as f32
        };
        let n = centroid(true) - centroid(false);
        let mid = |e: usize| {
            0.5 * (Vec3::from(corner(EDGES[e].0 as usize))
                + Vec3::from(corner(EDGES[e].1 as usize)))
        };
        let area: Vec3 = (0..cycle.len())
            .map(|i| mid(cycle[i]).cross(mid(cycle[(i + 1) % cycle.len()])))
            .sum();
        if area.dot(n) > 0.0 {
            cycle.reverse();
        }
        table.len[mask] = cycle.len() as u8;
        for (slot, &e) in table.edges[mask].iter_mut().zip(&cycle) {
            *slot = e as u8;
        }
    }
    table
}

/// Polygon of the plane `n·x = t` through the box `[lo, hi]`, in polygon order
/// (counter-clockwise seen from the side `n` points away from), with the parameter `λ`
/// of each vertex along its edge. Empty when the plane misses the box.
pub fn plane_box_polygon(lo: Vec3, hi: Vec3, n: Vec3, t: f32) -> Vec<(u8, f32)> {
    let pos = |c: usize| {
        let k = corner(c);
        Vec3::new(
            if k[0] > 0.0 { hi.x } else { lo.x },
            if k[1] > 0.0 { hi.y } else { lo.y },
            if k[2] > 0.0 { hi.z } else { lo.z },
        )
    };
    let d: [f32; 8] = std::array::from_fn(|c| n.dot(pos(c)));
    polygon_from_distances(&d, t).collect()
}

/// The cut edges of the plane at `t` for corner distances `d`, in polygon order, with
/// each vertex's parameter along its edge. An iterator, so slicing allocates nothing
/// per slice.
#[inline]
fn polygon_from_distances(d: &[f32; 8], t: f32) -> impl Iterator<Item = (u8, f32)> + '_ {
    let mask = corner_mask(d, t);
    let table = &*EDGE_TABLE;
    table.edges[mask][..table.len[mask] as usize]
        .iter()
        .map(move |&e| {
            let (a, b) = EDGES[e as usize];
            let (da, db) = (d[a as usize], d[b as usize]);
            (e, if db != da { (t - da) / (db - da) } else { 0.0 })
        })
}

/// Bit `c` set: corner `c` lies beyond the plane at `t` ([`EdgeTable`]).
#[inline]
fn corner_mask(d: &[f32; 8], t: f32) -> usize {
    (0..8).fold(0usize, |m, c| m | (((d[c] > t) as usize) << c))
}

/// What one brick's slicing gives besides its triangles: polygon count and
/// slice-index range (if any).
type BrickCut = (u32, Option<(i64, i64)>);

/// The counts of a frame's slice geometry without the geometry
/// ([`count_slice_bricks`]): what statistics and benchmarks report.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct SliceCounts {
    /// Distinct slice planes that produced at least one polygon.
    pub slices: u32,
    /// Polygons (each 3–6 vertices before triangulation).
    pub polygons: u32,
    /// Triangle-list vertices ([`SliceGeometry::vertices`]'s length).
    pub vertices: u64,
    /// Draw ranges ([`SliceGeometry::draws`]'s length).
    pub draws: u32,
}

impl SliceGeometry {
    /// The counts of this geometry.
    pub fn counts(&self) -> SliceCounts {
        SliceCounts {
            slices: self.slices,
            polygons: self.polygons,
            vertices: self.vertices.len() as u64,
            draws: self.draws.len() as u32,
        }
    }
}

/// Slice spacing (world units) that cuts the bounds into `slices` slabs along `dir`.
pub fn spacing_for_slices(bounds: ([f32; 3], [f32; 3]), dir: Vec3, slices: u32) -> f32 {
    let (lo, hi) = (Vec3::from(bounds.0), Vec3::from(bounds.1));
    let ext = (hi - lo).abs();
    let depth = ext.x * dir.x.abs() + ext.y * dir.y.abs() + ext.z * dir.z.abs();
    (depth / slices.max(1) as f32).max(f32::MIN_POSITIVE)
}

/// The per-frame constants of slicing one brick at a time ([`Slicer::cut`]).
struct Slicer<'a> {
    bricks: &'a [Brick],
    layout: &'a AtlasLayout,
    m: &'a DMat4,
    n: Vec3,
    a: f32,
    t_near: f32,
    delta: f32,
    mirrored: bool,
    /// The image's x and y directions in world space ([`Slicer::fan_apex`]).
    screen_x: Vec3,
    screen_y: Vec3,
}

impl<'a> Slicer<'a> {
    fn new(
        bricks: &'a [Brick],
        layout: &'a AtlasLayout,
        m: &'a DMat4,
        camera: &Camera,
        delta: f32,
    ) -> Self {
        let n = camera.view_dir();
        let screen_x = n.cross(camera.up).normalize_or_zero();
        Slicer {
            bricks,
            layout,
            m,
            n,
            a: n.dot(camera.target),
            t_near: n.dot(camera.eye) + camera.near,
            delta,
            mirrored: !super::world::preserves_orientation(m),
            screen_x,
            screen_y: screen_x.cross(n),
        }
    }

    /// Where brick `b`'s planes lie: its corner distances along the view direction and
    /// the range of global plane indices it owns.
    fn planes(&self, b: u32) -> ([f32; 8], i64, i64) {
        let (n, a, delta, m) = (self.n, self.a, self.delta, self.m);
        let cells = &self.bricks[b as usize].cells;
        let lo_c = Vec3::from(cells.lo.map(|x| x as f32));
        let size = Vec3::from(cells.size().map(|x| x as f32));
        let world = |c: usize| super::world::world_point(m, lo_c + size * Vec3::from(corner(c)));
        let d: [f32; 8] = std::array::from_fn(|c| n.dot(world(c)));
        let dmin = d.iter().copied().fold(f32::INFINITY, f32::min);
        let dmax = d.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let i_lo = ((dmin - a) / delta)
            .ceil()
            .max(((self.t_near - a) / delta).ceil()) as i64;
        let i_hi = ((dmax - a) / delta).ceil() as i64 - 1;
        (d, i_lo, i_hi)
    }

    /// The vertices [`Slicer::cut`] emits for brick `b` (the same planes and corner
    /// masks, no vertex made): sizes the frame's buffer before it is filled.
    fn vertex_count(&self, b: u32) -> u32 {
        let (d, i_lo, i_hi) = self.planes(b);
        let table = &*EDGE_TABLE;
        (i_lo..=i_hi)
            .map(|i| {
                let len = table.len[corner_mask(&d, self.a + i as f32 * self.delta)] as u32;
                if len >= 3 { 3 * (len - 2) } else { 0 }
            })
            .sum()
    }

    /// The vertex whose fan has the shortest diagonals on screen, measured as the
    /// pixel rows plus columns they cross. A rasterizer shades the pixel blocks along
    /// an inner edge once for each triangle beside it (lavapipe's 4×4 blocks: a
    /// tenth of brain's AMR frame), so short diagonals are cheaper; the triangles cover
    /// the same polygon either way.
    fn fan_apex(&self, poly: &[SliceVertex]) -> usize {
        let n = poly.len();
        if n <= 3 {
            return 0;
        }
        let at = |k: usize| Vec3::from(poly[k % n].position);
        let cost = |apex: usize| -> f32 {
            (2..n - 1)
                .map(|k| {
                    let d = at(apex + k) - at(apex);
                    d.dot(self.screen_x).abs() + d.dot(self.screen_y).abs()
                })
                .sum()
        };
        // A quad's fans from opposite corners are the same triangulation.
        let apices = if n == 4 { 2 } else { n };
        (1..apices)
            .fold((0, cost(0)), |best, a| {
                let c = cost(a);
                if c < best.1 { (a, c) } else { best }
            })
            .0
    }

    /// Emits brick `b`'s triangles, slices back to front, one triangle at a time.
    fn cut(&self, b: u32, mut emit: impl FnMut(&[SliceVertex; 3])) -> BrickCut {
        let (a, delta, m) = (self.a, self.delta, self.m);
        let (d, i_lo, i_hi) = self.planes(b);
        let brick = &self.bricks[b as usize];
        let place = self.layout.placements[b as usize];
        let dims = Vec3::from(self.layout.atlases[place.atlas as usize].map(|x| x as f32));
        let lo_c = Vec3::from(brick.cells.lo.map(|x| x as f32));
        let size = Vec3::from(brick.cells.size().map(|x| x as f32));
        // The brick's first sample sits `margin` ghost texels inside its box.
        let origin = Vec3::from(place.offset.map(|x| (x + self.layout.margin) as f32)) + 0.5;
        let mut polys = 0;
        let mut poly = [SliceVertex::default(); 6];
        for i in (i_lo..=i_hi).rev() {
            let t = a + i as f32 * delta;
            let mut len = 0;
            for (e, lambda) in polygon_from_distances(&d, t) {
                let (c0, c1) = EDGES[e as usize];
                let local = size
                    * Vec3::from(corner(c0 as usize)).lerp(Vec3::from(corner(c1 as usize)), lambda);
                poly[len] = SliceVertex {
                    position: super::world::world_point(m, lo_c + local).into(),
                    texcoord: ((origin + local) / dims).into(),
                };
                len += 1;
            }
            if len >= 3 {
                polys += 1;
                let apex = self.fan_apex(&poly[..len]);
                let v = |k: usize| poly[(apex + k) % len];
                for k in 1..len - 1 {
                    if self.mirrored {
                        emit(&[v(0), v(k + 1), v(k)]);
                    } else {
                        emit(&[v(0), v(k), v(k + 1)]);
                    }
                }
            }
        }
        (polys, (i_lo <= i_hi).then_some((i_lo, i_hi)))
    }
}

/// Slice polygons of all bricks for `camera`, bricks in `order` (back to front) and
/// slices within a brick back to front, on the global planes `n·x = n·target + i·Δ`.
/// A brick owns the planes with `t ∈ [min, max)` of its corner projections, so two
/// bricks sharing a face never both emit a plane lying in it. Slices nearer than the
/// camera's near plane are dropped.
///
/// Bricks are in voxel space; `world_from_voxel` maps them to world, where the planes,
/// `delta` and the camera live. The distances `n·(A·corner)` decide the cuts and the
/// edge parameters (an affine map keeps ratios along an edge), and the vertices carry
/// world positions. Triangles stay counter-clockwise seen from the eye when the affine
/// mirrors (det < 0): their vertex order is reversed then.
pub fn slice_bricks(
    bricks: &[Brick],
    order: &[u32],
    layout: &AtlasLayout,
    world_from_voxel: &DMat4,
    camera: &Camera,
    delta: f32,
) -> SliceGeometry {
    let slicer = Slicer::new(bricks, layout, world_from_voxel, camera, delta);
    // Two passes: count each brick's vertices, then fill each brick's part of one
    // exactly sized buffer in parallel, so the frame's geometry is held once (per-brick
    // buffers concatenated afterwards would hold it twice at the peak).
    let counts: Vec<u32> = order.par_iter().map(|&b| slicer.vertex_count(b)).collect();
    let total: usize = counts.iter().map(|&c| c as usize).sum();
    // Zeroed pages from the allocator: no pass writing defaults before the fill.
    let mut vertices: Vec<SliceVertex> = bytemuck::zeroed_vec(total);
    let mut parts = Vec::with_capacity(order.len());
    let mut rest = vertices.as_mut_slice();
    for &c in &counts {
        let (part, tail) = rest.split_at_mut(c as usize);
        parts.push(part);
        rest = tail;
    }
    let cuts: Vec<BrickCut> = order
        .par_iter()
        .zip(parts)
        .map(|(&b, part)| {
            let mut at = 0;
            let cut = slicer.cut(b, |tri| {
                part[at..at + 3].copy_from_slice(tri);
                at += 3;
            });
            debug_assert_eq!(at, part.len(), "brick {b}: vertex count and cut disagree");
            cut
        })
        .collect();
    let mut geo = SliceGeometry {
        vertices,
        spacing: delta,
        ..Default::default()
    };
    let mut ranges = Vec::new();
    let mut first = 0;
    for ((&b, &count), (polys, range)) in order.iter().zip(&counts).zip(cuts) {
        let atlas = layout.placements[b as usize].atlas;
        geo.polygons += polys;
        ranges.extend(range);
        push_draw(&mut geo.draws, atlas, first, count);
        first += count;
    }
    geo.slices = union_len(&mut ranges) as u32;
    geo
}

/// Vertices of scratch per worker of [`count_slice_bricks`] (72 KiB).
const COUNT_SCRATCH_VERTICES: usize = 3 << 10;

/// The counts [`slice_bricks`] would give (`slice_bricks(..).counts()`), doing the same
/// per-brick slicing, but each brick's triangles are dropped once counted: what timing
/// and counting slicing needs, without holding the frame's geometry.
pub fn count_slice_bricks(
    bricks: &[Brick],
    order: &[u32],
    layout: &AtlasLayout,
    world_from_voxel: &DMat4,
    camera: &Camera,
    delta: f32,
) -> SliceCounts {
    let slicer = Slicer::new(bricks, layout, world_from_voxel, camera, delta);
    let per_brick: Vec<(u32, BrickCut)> = order
        .par_iter()
        .map_init(
            || Vec::with_capacity(COUNT_SCRATCH_VERTICES),
            |verts: &mut Vec<SliceVertex>, &b| {
                let mut count = 0u32;
                let cut = slicer.cut(b, |tri| {
                    // The triangles are made, not used: keep the optimiser from skipping
                    // them, and the scratch at a fixed size however large the brick.
                    if verts.len() + 3 > COUNT_SCRATCH_VERTICES {
                        std::hint::black_box(verts.as_slice());
                        verts.clear();
                    }
                    verts.extend_from_slice(tri);
                    count += 3;
                });
                std::hint::black_box(verts.as_slice());
                verts.clear();
                (count, cut)
            },
        )
        .collect();
    let mut draws = Vec::new();
    let mut counts = SliceCounts::default();
    let mut ranges = Vec::new();
    for (&b, (count, (polys, range))) in order.iter().zip(per_brick) {
        let atlas = layout.placements[b as usize].atlas;
        push_draw(&mut draws, atlas, counts.vertices as u32, count);
        counts.vertices += count as u64;
        counts.polygons += polys;
        ranges.extend(range);
    }
    counts.draws = draws.len() as u32;
    counts.slices = union_len(&mut ranges) as u32;
    counts
}

/// Appends `count` vertices from `first` sampling `atlas` to `draws`, extending the
/// last range when it samples the same atlas.
fn push_draw(draws: &mut Vec<DrawRange>, atlas: u32, first: u32, count: u32) {
    match draws.last_mut() {
        Some(last) if last.atlas == atlas => last.vertex_count += count,
        _ if count > 0 => draws.push(DrawRange {
            atlas,
            first_vertex: first,
            vertex_count: count,
        }),
        _ => {}
    }
}

/// Number of integers in a union of closed ranges.
fn union_len(ranges: &mut [(i64, i64)]) -> i64 {
    ranges.sort_unstable();
    let mut total = 0;
    let mut cur: Option<(i64, i64)> = None;
    for &(lo, hi) in ranges.iter() {
        cur = match cur {
            Some((cl, ch)) if lo <= ch + 1 => Some((cl, ch.max(hi))),
            Some((cl, ch)) => {
                total += ch - cl + 1;
                Some((lo, hi))
            }
            None => Some((lo, hi)),
        };
    }
    if let Some((cl, ch)) = cur {
        total += ch - cl + 1;
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::brick::CellBox;
    use crate::core::pack::{PackOptions, pack};
    use crate::core::{Orbit, world};

    /// The two-pass fill of [`slice_bricks`] gives exactly the triangles, draws and
    /// counts of appending each brick's triangles in order (the one-pass algorithm),
    /// for bricks of many sizes, several views and a mirroring affine.
    #[test]
    fn two_pass_fill_equals_appending_brick_by_brick() {
        let mut bricks = Vec::new();
        for k in 0..3u32 {
            for j in 0..4u32 {
                for i in 0..5u32 {
                    let lo = [i * 7, j * 5, k * 9];
                    let size = [1 + (i + j) % 7, 1 + (j * 3 + k) % 5, 2 + (i * k) % 9];
                    bricks.push(Brick {
                        cells: CellBox::new(lo, [0, 1, 2].map(|a| lo[a] + size[a])),
                    });
                }
            }
        }
        let opts = PackOptions {
            max_extent: 12,
            ..Default::default()
        };
        let layout = pack(&bricks, opts).unwrap();
        assert!(layout.atlases.len() > 1, "want draws over several atlases");
        let order: Vec<u32> = (0..bricks.len() as u32).rev().collect();
        let mirrored = DMat4::from_cols_array(&[
            -0.8, 0.0, 0.0, 0.0, 0.1, 1.2, 0.0, 0.0, 0.0, 0.0, 0.7, 0.0, 5.0, 0.0, 1.0, 1.0,
        ]);
        let dims = [36, 21, 28];
        for m in [world::spacing_diagonal([1.0, 0.8, 1.3]), mirrored] {
            let (lo, hi) = world::bounds(&m, dims);
            let bounds = (lo.map(|x| x as f32), hi.map(|x| x as f32));
            for i in 0..6 {
                let orbit = Orbit {
                    azimuth_deg: 23.0 + 61.0 * i as f32,
                    elevation_deg: -50.0 + 19.0 * i as f32,
                    distance: if i == 3 { 0.3 } else { 1.7 },
                };
                let cam = Camera::orbit(bounds, orbit, 1.0);
                let delta = spacing_for_slices(bounds, cam.view_dir(), 97);
                let geo = slice_bricks(&bricks, &order, &layout, &m, &cam, delta);
                let slicer = Slicer::new(&bricks, &layout, &m, &cam, delta);
                let mut want = SliceGeometry {
                    spacing: delta,
                    ..Default::default()
                };
                let mut ranges = Vec::new();
                for &b in &order {
                    let first = want.vertices.len() as u32;
                    let (polys, range) = slicer.cut(b, |t| want.vertices.extend_from_slice(t));
                    let count = want.vertices.len() as u32 - first;
                    push_draw(
                        &mut want.draws,
                        layout.placements[b as usize].atlas,
                        first,
                        count,
                    );
                    want.polygons += polys;
                    ranges.extend(range);
                }
                want.slices = union_len(&mut ranges) as u32;
                assert!(want.polygons > 20, "{orbit:?}: {} polygons", want.polygons);
                assert_eq!(geo.vertices, want.vertices, "{orbit:?}");
                assert_eq!(geo.draws, want.draws, "{orbit:?}");
                assert_eq!(geo.counts(), want.counts(), "{orbit:?}");
                assert!(geo.draws.len() > 1, "{orbit:?}");
            }
        }
    }
}
