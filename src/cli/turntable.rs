//! `render --turntable N --out DIR/`: N frames around the volume from one upload
//! (`DIR/frame_0000.png`, …; the azimuth steps by 360°/N from `--camera`'s), each
//! frame's camera in `DIR/frames.json`, optionally `DIR/turntable.gif`. Every file is
//! written atomically ([`sparsevol::core::output`]).

use std::io::{IsTerminal, Write};
use std::path::Path;

use anyhow::{Context as _, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use sparsevol::core::frame::{FrameScene, Slicing, slice_frame};
use sparsevol::core::{Camera, Orbit, ViewFrame};
use sparsevol::gpu::{Context, Offscreen};
use sparsevol::headless::save_png;

/// GIF frame delay in milliseconds.
pub const GIF_DELAY_MS: u32 = 80;

/// What one turntable needs besides the uploaded offscreen host.
pub struct Turntable<'a> {
    pub scene: &'a FrameScene<'a>,
    pub slicing: Slicing,
    pub orbit: Orbit,
    /// The orbit's frame (`--view`, `--view-up`): the turntable turns about its up.
    pub view: ViewFrame,
    pub frames: u32,
    pub size: (u32, u32),
    pub background: [f32; 3],
    pub dir: &'a Path,
    pub gif: bool,
}

/// The file name of frame `i`.
pub fn frame_name(i: u32) -> String {
    format!("frame_{i:04}.png")
}

/// The camera of frame `i` of `n`.
pub fn orbit_at(orbit: Orbit, i: u32, n: u32) -> Orbit {
    let mut o = orbit;
    o.azimuth_deg = orbit.azimuth_deg + 360.0 * i as f32 / n as f32;
    o
}

fn progress(n: u32) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(n as u64);
    pb.set_style(
        ProgressStyle::with_template("turntable {bar:30} {pos}/{len} frames {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

/// Draws and writes the frames (the volume is already uploaded in `off`); returns the
/// sidecar's JSON, which is also written to `DIR/frames.json`.
pub fn write(ctx: &Context, off: &mut Offscreen, t: &Turntable<'_>) -> Result<serde_json::Value> {
    std::fs::create_dir_all(t.dir)
        .with_context(|| format!("creating the turntable directory {}", t.dir.display()))?;
    let (w, h) = t.size;
    if t.gif {
        // Every frame is kept for the encoder.
        sparsevol::core::budget::image(w, h, t.frames as u64)
            .check(&format!("{} {w}x{h} GIF frames", t.frames))?;
    }
    let pb = progress(t.frames);
    let mut cameras = Vec::new();
    let mut gif_frames = Vec::new();
    for i in 0..t.frames {
        let o = orbit_at(t.orbit, i, t.frames);
        let cam = Camera::orbit_in(t.scene.bounds, o, t.view, w as f32 / h as f32);
        let geo = slice_frame(t.scene, &cam, t.slicing);
        let fr = off.draw(ctx, &geo, cam.view_projection(), t.background)?;
        let image = off.read_image(ctx)?;
        let file = frame_name(i);
        save_png(&image, &t.dir.join(&file))?;
        cameras.push(json!({
            "index": i,
            "file": file,
            "azimuth_deg": o.azimuth_deg,
            "elevation_deg": o.elevation_deg,
            "distance": o.distance,
            "eye": cam.eye.to_array(),
            "target": cam.target.to_array(),
            "up": cam.up.to_array(),
            "fovy_deg": cam.fovy_deg,
            "aspect": cam.aspect,
            "near": cam.near,
            "far": cam.far,
            "view_projection": cam.view_projection().to_cols_array(),
            "upload_bytes": fr.upload_bytes,
            "draw_gpu_ms": fr.draw_gpu_ms,
        }));
        if t.gif {
            gif_frames.push(image);
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    let gif = if t.gif {
        let path = t.dir.join("turntable.gif");
        write_gif(&path, gif_frames)?;
        Some(path)
    } else {
        None
    };
    let sidecar = json!({
        "frames": t.frames,
        "width": w,
        "height": h,
        "step_deg": 360.0 / t.frames as f64,
        "gif": gif,
        "gif_delay_ms": t.gif.then_some(GIF_DELAY_MS),
        "cameras": cameras,
    });
    let path = t.dir.join("frames.json");
    sparsevol::core::output::write_atomic(&path, |f| {
        serde_json::to_writer_pretty(&mut *f, &sidecar).map_err(std::io::Error::other)?;
        f.write_all(b"\n")
    })?;
    Ok(sidecar)
}

/// An endlessly repeating GIF of `frames`, written atomically.
fn write_gif(path: &Path, frames: Vec<image::RgbaImage>) -> Result<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let delay = image::Delay::from_numer_denom_ms(GIF_DELAY_MS, 1);
    sparsevol::core::output::write_atomic(path, |f| {
        // Speed 10 of 30: NeuQuant palettes in seconds rather than minutes.
        let mut enc = GifEncoder::new_with_speed(f, 10);
        enc.set_repeat(Repeat::Infinite)
            .map_err(std::io::Error::other)?;
        enc.encode_frames(
            frames
                .into_iter()
                .map(|img| image::Frame::from_parts(img, 0, 0, delay)),
        )
        .map_err(std::io::Error::other)
    })?;
    Ok(())
}

/// `render --turntable N`: prepares and uploads once, then [`write`]s the frames into
/// `--out`. Every error path destroys the offscreen host before returning.
pub fn render(
    ctx: &Context,
    args: &super::render::RenderArgs,
    (w, h): (u32, u32),
    orbit: Orbit,
    background: [f32; 3],
) -> Result<serde_json::Value> {
    use sparsevol::core::blend::relevance_colormap;
    let frames = args.turntable.unwrap_or(1);
    sparsevol::gpu::offscreen::check_size(ctx, w, h)?;
    // A chunked source reads only the chunks the colormap needs, as `render` does.
    let (chunked, loaded) = super::lazy::open_for_upload(&args.source, &args.bricking)?;
    // The same view and bricking flags as `render` (the cost model bricks for the
    // slices drawn), so that frame 0 is `render`'s still.
    let (view, mut bricking) = super::render::view_and_bricking(ctx, args, &loaded)?;
    let tf = args.tf.resolve(&loaded)?;
    let blend: sparsevol::core::Blend = args.blend.into();
    let shading = super::render::shading_for(args, &mut bricking)?;
    let relevance_tf = relevance_colormap(&tf, blend, bricking.alpha_thres);
    let (scene, loaded, chunks) =
        super::lazy::prepare_either(chunked.as_ref(), loaded, relevance_tf, &bricking)?;
    let volume = std::sync::Arc::new(loaded.volume);
    let p = &scene.prepared;
    super::prepare::check_slices(&volume, p, args.slices, args.slice_spacing)?;
    let mut off = Offscreen::with_blend(ctx, w, h, blend)
        .with_context(|| format!("creating the {w}x{h} offscreen target (try a smaller --size)"))?;
    let result = (|| -> Result<_> {
        let pb = super::prepare::spinner("uploading bricks");
        off.renderer_mut()
            .set_shading(shading.map(|s| (s, super::render::normal_from_voxel(&volume))))?;
        let (_, upload) = off.load(ctx, volume.clone(), &tf, &p.tree.bricks, &p.layout)?;
        pb.finish_and_clear();
        let s = volume.spacing();
        let min_spacing = s.iter().copied().fold(f32::INFINITY, f32::min);
        let frame_scene = FrameScene::new(&volume, &p.tree, &p.layout);
        let slicing = match args.slice_spacing {
            Some(sp) => Slicing::Spacing(sp * min_spacing),
            None => Slicing::Count(args.slices),
        };
        let sidecar = write(
            ctx,
            &mut off,
            &Turntable {
                scene: &frame_scene,
                slicing,
                orbit,
                view,
                frames,
                size: (w, h),
                background,
                dir: &args.out,
                gif: args.gif,
            },
        )?;
        Ok((upload, sidecar))
    })();
    off.destroy(ctx);
    let (upload, sidecar) = result?;
    let mut out = json!({
        "dir": args.out,
        "dataset": loaded.name,
        "dims": volume.dims(),
        "method": scene.options.method,
        "blend": blend,
        "shade": shading,
        "device": ctx.device_name(),
        "bricks": p.tree.bricks.len(),
        "upload_bytes": upload.bytes,
        "turntable": sidecar,
    });
    if let Some(c) = chunks {
        out["chunks"] = c.0;
    }
    if !args.json {
        println!(
            "{} {blend}: {} bricks, uploaded {} bytes once; wrote {frames} frames{} and frames.json to {}",
            loaded.name,
            p.tree.bricks.len(),
            upload.bytes,
            if args.gif { ", turntable.gif" } else { "" },
            args.out.display()
        );
    }
    Ok(out)
}
