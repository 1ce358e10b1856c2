//! Slicing against brute-force plane–box intersection, and seamless slices across bricks.

use glam::{DMat4, Vec3};
use sparsevol::core::pack::{PackOptions, pack};
use sparsevol::core::slice::{
    EDGE_TABLE, EDGES, corner, plane_box_polygon, slice_bricks, spacing_for_slices,
};
use sparsevol::core::{Brick, Camera, CellBox, Orbit, SliceGeometry, world};

struct Rng(u64);
impl Rng {
    fn f(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
    fn unit(&mut self) -> Vec3 {
        loop {
            let v = Vec3::new(self.f(), self.f(), self.f()) * 2.0 - 1.0;
            if v.length() > 0.1 && v.length() < 1.0 {
                return v.normalize();
            }
        }
    }
}

fn box_corner(lo: Vec3, hi: Vec3, c: usize) -> Vec3 {
    lo + (hi - lo) * Vec3::from(corner(c))
}

/// Area vector (½ Σ vᵢ × vᵢ₊₁) of a closed polygon.
fn area_vec(p: &[Vec3]) -> Vec3 {
    (0..p.len())
        .map(|i| p[i].cross(p[(i + 1) % p.len()]))
        .sum::<Vec3>()
        * 0.5
}

#[test]
fn edge_table_agrees_with_brute_force_intersection() {
    let mut r = Rng(11);
    let mut sizes = [0usize; 7];
    for _ in 0..20_000 {
        let lo = Vec3::new(r.f(), r.f(), r.f()) * 10.0 - 5.0;
        let hi = lo + Vec3::new(r.f(), r.f(), r.f()) * 8.0 + 0.05;
        let n = r.unit();
        let d: Vec<f32> = (0..8).map(|c| n.dot(box_corner(lo, hi, c))).collect();
        let (dmin, dmax) = d
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        let t = dmin + (dmax - dmin) * (0.001 + 0.998 * r.f());
        // Brute force: every edge whose ends straddle the plane.
        let mut brute: Vec<Vec3> = Vec::new();
        for (a, b) in EDGES {
            let (pa, pb) = (
                box_corner(lo, hi, a as usize),
                box_corner(lo, hi, b as usize),
            );
            let (da, db) = (n.dot(pa), n.dot(pb));
            if (da > t) != (db > t) {
                brute.push(pa + (pb - pa) * ((t - da) / (db - da)));
            }
        }
        let poly: Vec<Vec3> = plane_box_polygon(lo, hi, n, t)
            .into_iter()
            .map(|(e, l)| {
                let (a, b) = EDGES[e as usize];
                box_corner(lo, hi, a as usize).lerp(box_corner(lo, hi, b as usize), l)
            })
            .collect();
        sizes[poly.len()] += 1;
        assert!((3..=6).contains(&poly.len()), "{} vertices", poly.len());
        // Same vertex set.
        assert_eq!(poly.len(), brute.len());
        for p in &poly {
            assert!(
                brute.iter().any(|q| (*p - *q).length() < 1e-3),
                "{p:?} not in {brute:?}"
            );
            assert!((n.dot(*p) - t).abs() < 1e-3, "vertex off the plane");
        }
        // Convex, counter-clockwise seen from the eye (the side n points away from).
        for i in 0..poly.len() {
            let (a, b, c) = (
                poly[i],
                poly[(i + 1) % poly.len()],
                poly[(i + 2) % poly.len()],
            );
            assert!(
                (b - a).cross(c - b).dot(n) <= 1e-4,
                "not convex / wrong winding"
            );
        }
        let area = area_vec(&poly);
        assert!(
            area.dot(n) < 0.0,
            "winding must be counter-clockwise seen from the eye"
        );
        // Area equals the brute-force convex hull's: sort the points by angle in the plane.
        let c = brute.iter().copied().sum::<Vec3>() / brute.len() as f32;
        let u = (brute[0] - c).normalize();
        let w = n.cross(u);
        brute.sort_by(|p, q| {
            let ap = (*p - c).dot(w).atan2((*p - c).dot(u));
            let aq = (*q - c).dot(w).atan2((*q - c).dot(u));
            ap.total_cmp(&aq)
        });
        let hull = area_vec(&brute).length();
        assert!(
            (area.length() - hull).abs() <= 1e-3 * hull.max(1.0),
            "{} vs {hull}",
            area.length()
        );
    }
    assert!(
        sizes[3] > 0 && sizes[4] > 0 && sizes[5] > 0 && sizes[6] > 0,
        "{sizes:?}"
    );
    // Realisable masks only: 2 · (1 + 8 + 12 + 6 + 24 + 6 + ...) entries are non-empty,
    // every non-empty one has 3..=6 edges.
    assert!(
        EDGE_TABLE
            .len
            .iter()
            .all(|&l| l == 0 || (3..=6).contains(&l))
    );
}

fn camera(orbit: Orbit, bounds: ([f32; 3], [f32; 3])) -> Camera {
    Camera::orbit(bounds, orbit, 1.0)
}

/// Triangle area per global plane index.
fn area_per_plane(g: &SliceGeometry, cam: &Camera) -> std::collections::BTreeMap<i64, f64> {
    let n = cam.view_dir();
    let a = n.dot(cam.target);
    let mut m = std::collections::BTreeMap::new();
    for tri in g.vertices.chunks_exact(3) {
        let p: Vec<Vec3> = tri.iter().map(|v| Vec3::from(v.position)).collect();
        let idx = (n.dot(p[0]) - a) / g.spacing;
        let i = idx.round();
        assert!(
            (idx - i).abs() < 1e-2,
            "vertex not on a global plane: {idx}"
        );
        let area = 0.5 * (p[1] - p[0]).cross(p[2] - p[0]).length() as f64;
        *m.entry(i as i64).or_insert(0.0) += area;
    }
    m
}

fn geometry(bricks: &[Brick], spacing: [f32; 3], cam: &Camera, delta: f32) -> SliceGeometry {
    geometry_in(bricks, &world::spacing_diagonal(spacing), cam, delta)
}

fn geometry_in(bricks: &[Brick], m: &DMat4, cam: &Camera, delta: f32) -> SliceGeometry {
    let layout = pack(bricks, PackOptions::default()).unwrap();
    let order: Vec<u32> = (0..bricks.len() as u32).collect();
    let g = slice_bricks(bricks, &order, &layout, m, cam, delta);
    // Texture coordinates stay inside each brick's sample-centre range.
    let mut v = 0;
    for d in &g.draws {
        let dims = Vec3::from(layout.atlases[d.atlas as usize].map(|x| x as f32));
        for vert in &g.vertices[d.first_vertex as usize..(d.first_vertex + d.vertex_count) as usize]
        {
            let tc = Vec3::from(vert.texcoord) * dims;
            assert!(
                tc.min_element() >= 0.5 - 1e-3 && tc.cmple(dims - 0.5 + 1e-3).all(),
                "{tc:?} {dims:?}"
            );
            v += 1;
        }
    }
    assert_eq!(v, g.vertices.len());
    g
}

#[test]
fn face_sharing_bricks_slice_like_their_union() {
    let spacing = [1.0, 0.7, 1.3];
    let a = Brick {
        cells: CellBox::new([0, 0, 0], [8, 10, 6]),
    };
    let b = Brick {
        cells: CellBox::new([8, 0, 0], [20, 10, 6]),
    };
    let u = Brick {
        cells: CellBox::new([0, 0, 0], [20, 10, 6]),
    };
    let bounds = ([0.0; 3], [20.0, 7.0, 7.8]);
    let mut orbits: Vec<Orbit> = (0..12)
        .map(|i| Orbit {
            azimuth_deg: 31.0 * i as f32,
            elevation_deg: -60.0 + 11.0 * i as f32,
            distance: 1.5,
        })
        .collect();
    // Axis-aligned view: slice planes parallel to the shared face.
    orbits.push(Orbit {
        azimuth_deg: 90.0,
        elevation_deg: 0.0,
        distance: 2.0,
    });
    for orbit in orbits {
        let mut cam = camera(orbit, bounds);
        if orbit.azimuth_deg == 90.0 {
            // Put a plane exactly on the shared face x = 8: planes are n·x = n·target + iΔ.
            cam.target.x = 8.0;
            cam.eye = cam.target + Vec3::X * 40.0;
        }
        let delta = spacing_for_slices(bounds, cam.view_dir(), 37);
        let split = geometry(&[a, b], spacing, &cam, delta);
        let whole = geometry(&[u], spacing, &cam, delta);
        let (ps, pw) = (area_per_plane(&split, &cam), area_per_plane(&whole, &cam));
        assert_eq!(
            ps.keys().collect::<Vec<_>>(),
            pw.keys().collect::<Vec<_>>(),
            "{orbit:?}: planes differ"
        );
        for (i, w) in &pw {
            let s = ps[i];
            assert!(
                (s - w).abs() <= 1e-3 * w.max(1.0),
                "{orbit:?} plane {i}: split {s} vs whole {w} (gap or overlap)"
            );
        }
        assert_eq!(split.slices, whole.slices);
        assert!(split.polygons >= whole.polygons);
    }
}

#[test]
fn slices_back_to_front_and_near_plane_drops() {
    let bricks = [Brick {
        cells: CellBox::new([0; 3], [16, 16, 16]),
    }];
    let bounds = ([0.0; 3], [16.0; 3]);
    let cam = camera(
        Orbit {
            azimuth_deg: 20.0,
            elevation_deg: 10.0,
            distance: 2.0,
        },
        bounds,
    );
    let delta = spacing_for_slices(bounds, cam.view_dir(), 50);
    let g = geometry(&bricks, [1.0; 3], &cam, delta);
    assert!((49..=51).contains(&g.slices), "{}", g.slices);
    // Distance along the view axis never increases through the vertex stream.
    let n = cam.view_dir();
    let d: Vec<f32> = g
        .vertices
        .chunks_exact(3)
        .map(|t| n.dot(Vec3::from(t[0].position)))
        .collect();
    assert!(
        d.windows(2).all(|w| w[1] <= w[0] + 1e-4),
        "slices not back to front"
    );
    // An eye inside the volume: nothing nearer than the near plane survives.
    let mut inside = cam;
    inside.eye = Vec3::new(8.0, 8.0, 8.0);
    inside.target = Vec3::new(8.0, 8.0, 0.0);
    inside.near = 0.5;
    let g = geometry(&bricks, [1.0; 3], &inside, 0.25);
    let n = inside.view_dir();
    assert!(
        g.vertices
            .iter()
            .all(|v| n.dot(Vec3::from(v.position) - inside.eye) >= 0.5 - 1e-4)
    );
    assert!((30..=33).contains(&g.slices), "{}", g.slices);
}

/// Under an oblique, anisotropic affine, with and without a mirror: the vertices lie on
/// the world planes, inside the transformed box, two face-sharing bricks slice like
/// their union, and every triangle is counter-clockwise seen from the eye.
#[test]
fn oblique_and_mirrored_affines_slice_on_world_planes() {
    let a = Brick {
        cells: CellBox::new([0, 0, 0], [8, 10, 6]),
    };
    let b = Brick {
        cells: CellBox::new([8, 0, 0], [20, 10, 6]),
    };
    let u = Brick {
        cells: CellBox::new([0, 0, 0], [20, 10, 6]),
    };
    let rot = glam::DMat3::from_rotation_z(0.5) * glam::DMat3::from_rotation_x(0.35);
    let cols = |mirror: f64| {
        let c = [
            rot.x_axis * 0.9,
            rot.y_axis * 1.6,
            rot.z_axis * 0.6 * mirror,
        ];
        world::from_columns(c.map(|v| v.to_array()), [-30.0, 12.5, 4.0])
    };
    for mirror in [1.0, -1.0] {
        let m = cols(mirror);
        assert_eq!(world::preserves_orientation(&m), mirror > 0.0);
        let (lo, hi) = world::bounds(&m, [21, 11, 7]);
        let bounds = (lo.map(|x| x as f32), hi.map(|x| x as f32));
        for i in 0..8 {
            let cam = camera(
                Orbit {
                    azimuth_deg: 47.0 * i as f32,
                    elevation_deg: -50.0 + 13.0 * i as f32,
                    distance: 1.7,
                },
                bounds,
            );
            let delta = spacing_for_slices(bounds, cam.view_dir(), 29);
            let split = geometry_in(&[a, b], &m, &cam, delta);
            let whole = geometry_in(&[u], &m, &cam, delta);
            assert!(whole.polygons > 10, "{}", whole.polygons);
            let (ps, pw) = (area_per_plane(&split, &cam), area_per_plane(&whole, &cam));
            assert_eq!(ps.keys().collect::<Vec<_>>(), pw.keys().collect::<Vec<_>>());
            for (k, w) in &pw {
                assert!((ps[k] - w).abs() <= 1e-3 * w.max(1.0), "plane {k}");
            }
            for tri in whole.vertices.chunks_exact(3) {
                let p: Vec<Vec3> = tri.iter().map(|v| Vec3::from(v.position)).collect();
                for q in &p {
                    let v = world::voxel_point(&m, *q);
                    assert!(
                        v.cmpge(Vec3::splat(-1e-3)).all()
                            && v.cmple(Vec3::new(20.0, 10.0, 6.0) + 1e-3).all(),
                        "vertex {q} maps to {v}, outside the grid"
                    );
                }
                let normal = (p[1] - p[0]).cross(p[2] - p[0]);
                if normal.length() < 1e-5 {
                    continue; // a sliver through a corner: no orientation
                }
                assert!(
                    normal.dot(cam.eye - p[0]) > 0.0,
                    "mirror {mirror}: a triangle is clockwise seen from the eye"
                );
            }
        }
    }
}

/// Each polygon is fanned from the vertex whose diagonals cross the fewest pixel rows
/// plus columns (brute force over all apices), its triangles keep one winding, and
/// they tile the polygon.
#[test]
fn fans_take_the_shortest_screen_diagonals() {
    let mut r = Rng(29);
    let (mut polygons, mut improved) = (0, 0);
    for _ in 0..60 {
        let lo = [0, 1, 2].map(|_| (r.f() * 10.0) as u32);
        let hi = [0, 1, 2].map(|a| lo[a] + 2 + (r.f() * 30.0) as u32);
        let bricks = [Brick {
            cells: CellBox::new(lo, hi),
        }];
        let orbit = Orbit {
            azimuth_deg: 360.0 * r.f(),
            elevation_deg: 170.0 * r.f() - 85.0,
            distance: 1.5 + r.f(),
        };
        let cam = camera(orbit, ([0.0; 3], [40.0; 3]));
        let n = cam.view_dir();
        let sx = n.cross(cam.up).normalize();
        let sy = sx.cross(n);
        let l1 = |d: Vec3| d.dot(sx).abs() + d.dot(sy).abs();
        let delta = spacing_for_slices(([0.0; 3], [40.0; 3]), n, 40);
        let g = geometry(&bricks, [1.0; 3], &cam, delta);
        let tris: Vec<[Vec3; 3]> = g
            .vertices
            .chunks_exact(3)
            .map(|t| [0, 1, 2].map(|i| Vec3::from(t[i].position)))
            .collect();
        let mut i = 0;
        while i < tris.len() {
            // One polygon: the run of triangles fanned from one apex.
            let mut j = i + 1;
            while j < tris.len() && tris[j][0] == tris[i][0] && tris[j][1] == tris[j - 1][2] {
                j += 1;
            }
            let mut poly = vec![tris[i][0], tris[i][1]];
            poly.extend(tris[i..j].iter().map(|t| t[2]));
            let k = poly.len();
            let fan_cost = |apex: usize| -> f32 {
                (2..k - 1)
                    .map(|m| l1(poly[(apex + m) % k] - poly[apex]))
                    .sum()
            };
            let best = (0..k).map(fan_cost).fold(f32::INFINITY, f32::min);
            assert!(
                fan_cost(0) <= best + 1e-4 * (1.0 + best),
                "fan apex costs {} but the best apex {best}",
                fan_cost(0)
            );
            if (1..k).any(|a| fan_cost(a) > fan_cost(0) + 1e-3) {
                improved += 1;
            }
            let whole = area_vec(&poly);
            let parts: Vec<Vec3> = tris[i..j].iter().map(|t| area_vec(t)).collect();
            for p in &parts {
                assert!(p.dot(whole) >= 0.0, "a triangle winds the other way");
            }
            let sum: f32 = parts.iter().map(|p| p.length()).sum();
            assert!((sum - whole.length()).abs() <= 1e-3 * whole.length().max(1.0));
            polygons += 1;
            i = j;
        }
    }
    assert!(polygons > 500, "{polygons} polygons");
    assert!(
        improved * 4 > polygons,
        "only {improved} of {polygons} had a worse apex"
    );
}

/// The sections of box `lo..hi` by the planes `n·x = t` `delta` apart, the first at
/// `phase · delta` past the box's nearest corner (brute force: `plane_box_polygon`).
fn sections(lo: Vec3, hi: Vec3, n: Vec3, delta: f32, phase: f32) -> Vec<Vec<Vec3>> {
    let d: Vec<f32> = (0..8).map(|c| n.dot(box_corner(lo, hi, c))).collect();
    let dmax = d.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut t = d.iter().copied().fold(f32::INFINITY, f32::min) + delta * phase;
    let mut out = Vec::new();
    while t < dmax {
        out.push(
            plane_box_polygon(lo, hi, n, t)
                .into_iter()
                .map(|(e, l)| {
                    let (a, b) = EDGES[e as usize];
                    box_corner(lo, hi, a as usize).lerp(box_corner(lo, hi, b as usize), l)
                })
                .collect(),
        );
        t += delta;
    }
    out
}

/// The outline term of the cost model (`FrameShape::edges`): over all view directions,
/// the perimeters of a box's parallel sections `Δ` apart sum to `(π/4)·S/Δ` on average,
/// `S` being its surface area. Checked by slicing a box along random directions.
#[test]
fn section_outlines_average_to_pi_over_4_of_the_surface() {
    let (lo, hi) = (Vec3::ZERO, Vec3::new(40.0, 25.0, 10.0));
    let surface = 2.0 * (40.0 * 25.0 + 25.0 * 10.0 + 10.0 * 40.0);
    let delta = 0.5;
    let mut r = Rng(41);
    let directions = 3000;
    let mut mean = 0.0f64;
    for _ in 0..directions {
        let n = r.unit();
        let perimeters: f64 = sections(lo, hi, n, delta, r.f())
            .iter()
            .map(|p| {
                (0..p.len())
                    .map(|i| (p[(i + 1) % p.len()] - p[i]).length() as f64)
                    .sum::<f64>()
            })
            .sum();
        mean += perimeters / directions as f64;
    }
    let want = std::f64::consts::FRAC_PI_4 * surface / delta as f64;
    assert!(
        (mean - want).abs() <= 0.02 * want,
        "sections' outlines {mean:.0} against (π/4)·S/Δ = {want:.0}"
    );
}

/// The fragment term of the cost model (`FrameShape::fragments`): slices spread over
/// the depth along the view, so over all view directions a box's sections sum to
/// `V · slices · mean(1 / depth)` in area. Checked by slicing a flat box (the shape the
/// diagonal-based estimate missed) and a cube along random directions.
#[test]
fn section_areas_average_to_the_fragment_estimate() {
    use sparsevol::core::cost::FrameShape;
    for (cells, seed) in [([60u32, 40, 6], 5u64), ([30, 30, 30], 6)] {
        let (lo, hi) = (Vec3::ZERO, Vec3::from(cells.map(|c| c as f32)));
        let volume: f64 = cells.iter().map(|&c| c as f64).product();
        let slices = 40;
        let mut r = Rng(seed);
        let directions = 4000;
        let mut mean = 0.0f64;
        for _ in 0..directions {
            let n = r.unit();
            let delta = spacing_for_slices((lo.into(), hi.into()), n, slices);
            let areas: f64 = sections(lo, hi, n, delta, r.f())
                .iter()
                .map(|p| area_vec(p).length() as f64)
                .sum();
            mean += areas / directions as f64;
        }
        // With one pixel per cell face, fragments are section areas.
        let f = FrameShape::new(cells, [1.0; 3], slices, 1, 1);
        let one_pixel = f.diag_cells() * f.diag_cells() / f.pixels;
        let want = f.fragments(volume as u64) * one_pixel;
        assert!(
            (mean - want).abs() <= 0.02 * want,
            "{cells:?}: sections {mean:.0} against the estimate {want:.0}"
        );
        // Slices over the diagonal (the estimate before) missed the flat box by > 25 %.
        let by_diagonal = volume * slices as f64 / f.diag_cells();
        if cells[2] < 10 {
            assert!(
                mean > 1.25 * by_diagonal,
                "{mean:.0} against {by_diagonal:.0}"
            );
        }
    }
}
