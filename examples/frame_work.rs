//! What a frame asks of a block rasterizer, beside its measured draw time: triangles,
//! covered fragments, and the pixels of the 4×4 blocks the triangles touch (lavapipe
//! shades whole blocks, so blocks along outlines and inner diagonals cost extra).
//! Fitting draw times to fragments and blocks is how the cost model's outline term
//! (`c_edge`, `core::cost`) was found.
//!
//! `cargo run --release --example frame_work -- NAME METHOD [SLICES] [FRAMES]`, METHOD
//! amr (the built-in lavapipe cost model) | seed (η 0.85, m 8) | octree:LEAF | full,
//! e.g. `-- brain amr 900 3`. Full-size data set, image 764×793, default camera.

use std::sync::Arc;
use std::time::Instant;

use glam::Vec4;
use sparsevol::core::amr::AmrOptions;
use sparsevol::core::bricking::{BrickingOptions, Method, prepare};
use sparsevol::core::cost::{CostModel, FrameShape};
use sparsevol::core::datasets;
use sparsevol::core::frame::{FrameScene, Slicing, slice_frame};
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::{Camera, Orbit, SliceVertex};
use sparsevol::gpu::{Context, ContextDesc, Offscreen, Validation};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = args.first().map_or("brain", String::as_str);
    let method = args.get(1).map_or("amr", String::as_str);
    let slices: u32 = args.get(2).map_or(Ok(900), |s| s.parse())?;
    let frames: u32 = args.get(3).map_or(Ok(3), |s| s.parse())?;
    let (w, h) = (764u32, 793u32);
    let volume = datasets::generate(name, 1.0, 1, &|_, _| {})?;
    let tf = datasets::default_colormap(name, &volume)?;
    let mut opts = BrickingOptions::default();
    opts.pack.texel_bytes = volume.voxel_type().texel_size() as u32;
    opts.pack.max_extent = 2048; // lavapipe's 3D image limit
    match method {
        "amr" => {
            let d = volume.dims();
            let cells = [0, 1, 2].map(|a| (d[a] as u32).saturating_sub(1));
            let mut f = FrameShape::new(cells, volume.spacing(), 1, w, h);
            f.slices = slices as f64;
            let wts = CostModel::lavapipe().weights(&f);
            opts.amr = AmrOptions::cost_model(wts, 4); // the CLI's COST_MIN_EXTENT
        }
        "seed" => {}
        "full" => opts.method = Method::Full,
        m if m.starts_with("octree:") => {
            opts.method = Method::Octree;
            opts.octree.leaf_size = m[7..].parse()?;
        }
        m => return Err(format!("method `{m}`: expected amr, seed, octree:LEAF or full").into()),
    }
    let pyramid = Pyramid::build(&volume, PyramidOptions::default(), &|_, _| {})?;
    let prepared = prepare(&volume, &pyramid, &tf, &opts)?;
    let volume = Arc::new(volume);
    let scene = FrameScene::new(&volume, &prepared.tree, &prepared.layout);
    let cam = Camera::orbit(scene.bounds, Orbit::default(), w as f32 / h as f32);
    let geo = slice_frame(&scene, &cam, Slicing::Count(slices));
    let vp = cam.view_projection();
    let px: Vec<[f64; 2]> = geo
        .vertices
        .iter()
        .map(|v| {
            let c = vp * Vec4::new(v.position[0], v.position[1], v.position[2], 1.0);
            [
                ((c.x / c.w + 1.0) * 0.5 * w as f32) as f64,
                ((c.y / c.w + 1.0) * 0.5 * h as f32) as f64,
            ]
        })
        .collect();
    let work = BlockWork::of(&geo.vertices, &px);

    let ctx = Context::new(&ContextDesc {
        app_name: "frame_work".into(),
        device_filter: std::env::var("SPARSEVOL_DEVICE").ok(),
        validation: Validation::Off,
    })?;
    let drawn = (|| -> Result<Vec<f64>, Box<dyn std::error::Error>> {
        let mut off = Offscreen::new(&ctx, w, h)?;
        let times = (|| -> Result<Vec<f64>, Box<dyn std::error::Error>> {
            let p = &prepared;
            off.load(&ctx, volume.clone(), &tf, &p.tree.bricks, &p.layout)?;
            let mut ms = Vec::new();
            for _ in 0..frames.max(1) {
                let t = Instant::now();
                off.draw(&ctx, &geo, vp, [0.0; 3])?;
                ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            Ok(ms)
        })();
        off.destroy(&ctx);
        times
    })();
    // SAFETY: the offscreen host, the only thing made with it, is destroyed.
    unsafe { ctx.destroy() };
    let mut ms = drawn?;
    ms.sort_by(f64::total_cmp);
    println!(
        "{name} {method}: {} bricks, {} cells covered, {} polygons, {} triangles; \
         {:.3e} fragments, block pixels {:.3e} ({:.2}× the fragments; {:.3e} if each \
         polygon were one primitive); draw median {:.0} ms over {} frames",
        prepared.tree.bricks.len(),
        prepared.tree.covered_cells(),
        geo.polygons,
        work.triangles,
        work.fragments,
        work.block_pixels,
        work.block_pixels / work.fragments.max(1.0),
        work.polygon_block_pixels,
        ms[ms.len() / 2],
        ms.len(),
    );
    Ok(())
}

/// What a triangle list asks of a rasterizer shading 4×4 blocks.
struct BlockWork {
    triangles: u64,
    /// Covered pixels (triangle areas).
    fragments: f64,
    /// Pixels of the blocks each triangle touches, summed over triangles.
    block_pixels: f64,
    /// The same with each fan (one slice polygon) as one primitive.
    polygon_block_pixels: f64,
}

impl BlockWork {
    /// `px`: the vertices in pixels. A polygon is a run of triangles fanned from one
    /// apex, which `slice_frame` emits first in each of them.
    fn of(vertices: &[SliceVertex], px: &[[f64; 2]]) -> BlockWork {
        let mut w = BlockWork {
            triangles: 0,
            fragments: 0.0,
            block_pixels: 0.0,
            polygon_block_pixels: 0.0,
        };
        let mut polygon: Vec<[f64; 2]> = Vec::new();
        let mut apex: Option<[f32; 3]> = None;
        for (t, v) in px.chunks_exact(3).zip(vertices.chunks_exact(3)) {
            w.triangles += 1;
            w.fragments += ((t[1][0] - t[0][0]) * (t[2][1] - t[0][1])
                - (t[2][0] - t[0][0]) * (t[1][1] - t[0][1]))
                .abs()
                * 0.5;
            w.block_pixels += 16.0 * blocks_touched(t) as f64;
            if apex == Some(v[0].position) {
                polygon.push(t[2]);
            } else {
                w.polygon_block_pixels += 16.0 * blocks_touched(&polygon) as f64;
                polygon = t.to_vec();
            }
            apex = Some(v[0].position);
        }
        w.polygon_block_pixels += 16.0 * blocks_touched(&polygon) as f64;
        w
    }
}

/// 4×4 pixel blocks a convex polygon's rows touch (per 4-pixel band: its x extent).
fn blocks_touched(p: &[[f64; 2]]) -> u64 {
    const S: f64 = 4.0;
    if p.len() < 3 {
        return 0;
    }
    let y0 = p.iter().map(|q| q[1]).fold(f64::INFINITY, f64::min);
    let y1 = p.iter().map(|q| q[1]).fold(f64::NEG_INFINITY, f64::max);
    let mut n = 0;
    let mut band = (y0 / S).floor();
    while band * S < y1 {
        let (lo, hi) = (band * S, band * S + S);
        let (mut xmin, mut xmax) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..p.len() {
            let (a, b) = (p[i], p[(i + 1) % p.len()]);
            if a[1] >= lo && a[1] <= hi {
                xmin = xmin.min(a[0]);
                xmax = xmax.max(a[0]);
            }
            for y in [lo, hi] {
                if (a[1] - y) * (b[1] - y) < 0.0 {
                    let x = a[0] + (b[0] - a[0]) * (y - a[1]) / (b[1] - a[1]);
                    xmin = xmin.min(x);
                    xmax = xmax.max(x);
                }
            }
        }
        if xmax >= xmin {
            n += ((xmax / S).floor() - (xmin / S).floor()) as u64 + 1;
        }
        band += 1.0;
    }
    n
}
