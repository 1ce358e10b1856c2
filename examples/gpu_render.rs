//! The GPU path end to end, as `sparsevol render` will run it: data set → pyramid →
//! bricks → atlas → upload → per frame: order, slices, draw → PNG, with timings.
//!
//! `cargo run --release --example gpu_render -- NAME SCALE METHOD [SLICES] [FRAMES] [OUT.png]`
//! e.g. `-- neurons 1 amr 1200 5 neurons.png`. Image 764×793, default camera.

use std::sync::Arc;
use std::time::Instant;

use sparsevol::core::bricking::{BrickingOptions, Method, prepare};
use sparsevol::core::datasets;
use sparsevol::core::frame::{FrameScene, Slicing, slice_frame};
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::{Camera, Orbit};
use sparsevol::gpu::{Context, ContextDesc, Offscreen, Validation};
use sparsevol::headless::save_png;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = args.first().map_or("neurons", String::as_str);
    let scale: f32 = args.get(1).map_or(Ok(0.25), |s| s.parse())?;
    let method: Method = args.get(2).map_or(Ok(Method::Amr), |s| s.parse())?;
    let slices: u32 = args.get(3).map_or(Ok(1200), |s| s.parse())?;
    let frames: u32 = args.get(4).map_or(Ok(3), |s| s.parse())?;
    let out = args.get(5).cloned();
    let (w, h) = (764u32, 793u32);

    let ctx = Context::new(&ContextDesc {
        app_name: "sparsevol example".into(),
        device_filter: std::env::var("SPARSEVOL_DEVICE").ok(),
        validation: Validation::Off,
    })?;
    let volume = datasets::generate(name, scale, 1, &|_, _| {})?;
    let tf = datasets::default_colormap(name, &volume)?;
    let t = Instant::now();
    let pyramid = Pyramid::build(&volume, PyramidOptions::default(), &|_, _| {})?;
    let pyramid_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut opts = BrickingOptions {
        method,
        ..Default::default()
    };
    opts.pack.texel_bytes = volume.voxel_type().texel_size() as u32;
    opts.pack.max_extent = ctx.properties().limits.max_image_dimension3_d;
    let t = Instant::now();
    let prepared = prepare(&volume, &pyramid, &tf, &opts)?;
    let prepare_ms = t.elapsed().as_secs_f64() * 1e3;
    let volume = Arc::new(volume);

    let mut off = Offscreen::new(&ctx, w, h)?;
    let (_, up) = off.load(
        &ctx,
        volume.clone(),
        &tf,
        &prepared.tree.bricks,
        &prepared.layout,
    )?;
    // Host memcpy of the same bytes, for comparison.
    let src = vec![1u8; up.bytes as usize];
    let mut dst = vec![0u8; up.bytes as usize];
    dst.copy_from_slice(std::hint::black_box(&src)); // first touch: page faults
    let t = Instant::now();
    dst.copy_from_slice(std::hint::black_box(&src));
    let memcpy_ms = t.elapsed().as_secs_f64() * 1e3;
    std::hint::black_box(&dst);

    let scene = FrameScene::new(&volume, &prepared.tree, &prepared.layout);
    let mut frame_ms = Vec::new();
    let (mut slice_ms, mut draw_ms, mut polygons) = (0.0, 0.0, 0);
    for f in 0..frames.max(1) {
        let t = Instant::now();
        let mut orbit = Orbit::default();
        orbit.azimuth_deg += f as f32;
        let cam = Camera::orbit(scene.bounds, orbit, w as f32 / h as f32);
        let t_slice = Instant::now();
        let geo = slice_frame(&scene, &cam, Slicing::Count(slices));
        slice_ms = t_slice.elapsed().as_secs_f64() * 1e3;
        polygons = geo.polygons;
        let fr = off.draw(&ctx, &geo, cam.view_projection(), [0.0; 3])?;
        draw_ms = fr.draw_gpu_ms;
        frame_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let t = Instant::now();
    let img = off.read_image(&ctx)?;
    let readback_ms = t.elapsed().as_secs_f64() * 1e3;
    if let Some(path) = out {
        save_png(&img, std::path::Path::new(&path))?;
    }
    frame_ms.sort_by(f64::total_cmp);
    let [x, y, z] = volume.dims();
    println!(
        "{name} {x}x{y}x{z} {method} on {}: {} bricks, atlas {} bytes in {} atlases; pyramid {pyramid_ms:.0} ms, prepare {prepare_ms:.1} ms",
        ctx.device_name(),
        prepared.tree.bricks.len(),
        prepared.layout.bytes(),
        prepared.layout.atlases.len(),
    );
    println!(
        "upload {} bytes, {} regions, {} chunks: GPU {:.1} ms ({:.0} MB/s), wall {:.1} ms ({:.0} MB/s), gather {:.1} ms; memcpy {memcpy_ms:.1} ms ({:.0} MB/s)",
        up.bytes,
        up.regions,
        up.chunks,
        up.gpu_ms,
        up.gpu_mb_per_s(),
        up.wall_ms,
        up.wall_mb_per_s(),
        up.gather_ms,
        up.bytes as f64 / 1e3 / memcpy_ms.max(1e-6),
    );
    println!(
        "{slices} slices, {polygons} polygons: slice {slice_ms:.1} ms, draw (GPU) {draw_ms:.1} ms, frame median {:.1} ms over {} frames, readback {readback_ms:.1} ms",
        frame_ms[frame_ms.len() / 2],
        frame_ms.len()
    );
    off.destroy(&ctx);
    // SAFETY: the offscreen host, the only thing made with it, is destroyed.
    unsafe { ctx.destroy() };
    Ok(())
}
