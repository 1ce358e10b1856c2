//! `sparsevol render`: the GPU path end to end, headless, to a PNG.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context as _, Result, bail};
use clap::Args;
use serde_json::json;

use sparsevol::core::blend::relevance_colormap;
use sparsevol::core::frame::{FrameScene, Slicing, slice_frame};
use sparsevol::core::shade::{NormalMatrix, Shading, normal_from_affine};
use sparsevol::core::{Camera, Orbit};
use sparsevol::gpu::{Context, ContextDesc, Offscreen, Validation, memory};
use sparsevol::headless::save_png;

use super::args::{BlendArg, ShadeArgs};
use super::prepare::{BrickingArgs, median, spinner};
use super::source::{SourceArgs, TfArgs};

#[derive(Args, Debug)]
pub struct RenderArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    #[command(flatten)]
    pub tf: TfArgs,
    #[command(flatten)]
    pub channels: super::channels::ChannelArgs,
    #[command(flatten)]
    pub bricking: BrickingArgs,
    /// Image size WxH.
    #[arg(long, default_value = "764x793", value_parser = super::args::size, value_name = super::args::SIZE_TEXT)]
    pub size: String,
    /// View-aligned slices through the volume's depth.
    #[arg(long, default_value_t = 1200, conflicts_with = "slice_spacing", value_parser = super::args::slices, value_name = super::args::SLICES.text)]
    pub slices: u32,
    /// Slice distance in units of the smallest voxel spacing (instead of --slices).
    #[arg(long = "slice-spacing", value_parser = super::args::slice_spacing, value_name = super::args::SLICE_SPACING.text)]
    pub slice_spacing: Option<f32>,
    /// Camera: azimuth, elevation (degrees), distance (bounds diagonals); default
    /// 30,20,1.6, or 0,0,1.6 with --view (straight from that side).
    #[arg(long, allow_hyphen_values = true, value_parser = super::args::camera, value_name = super::args::CAMERA_TEXT)]
    pub camera: Option<String>,
    /// The world direction shown as up; the orbit turns about it (default +y).
    #[arg(long = "view-up", allow_hyphen_values = true, conflicts_with = "view", value_parser = super::args::view_up, value_name = super::args::VIEW_UP_TEXT)]
    pub view_up: Option<String>,
    /// Look from this side of a volume in a named anatomical space (NIfTI sform/qform,
    /// NRRD `space`, MetaImage); up is superior (anterior for superior/inferior).
    #[arg(long, value_parser = super::args::view, value_name = super::args::VIEW_TEXT)]
    pub view: Option<String>,
    /// Background colour R,G,B in 0..1.
    #[arg(long, default_value = "0,0,0", value_parser = super::args::background, value_name = super::args::RGB_TEXT)]
    pub background: String,
    /// Output PNG (top row is the camera's up); with --turntable a directory.
    #[arg(long, default_value = "sparsevol.png")]
    pub out: PathBuf,
    /// How samples along a ray become a pixel.
    #[arg(long, value_enum, default_value_t = BlendArg::Composite)]
    pub blend: BlendArg,
    #[command(flatten)]
    pub shade: ShadeArgs,
    /// Write N frames around the volume into the --out directory (frame_0000.png, …;
    /// the azimuth steps by 360/N degrees from --camera's) and their cameras in
    /// frames.json; uploaded once, drawn N times.
    #[arg(long, value_parser = super::args::turntable, value_name = super::args::TURNTABLE.text, conflicts_with_all = ["frames", "orbit"])]
    pub turntable: Option<u32>,
    /// With --turntable: also write DIR/turntable.gif (looping).
    #[arg(long, requires = "turntable")]
    pub gif: bool,
    /// Render this many timed frames and report the median; the PNG is the picture of
    /// `--camera` either way.
    #[arg(long, default_value_t = 1, value_parser = super::args::frames, value_name = super::args::FRAMES.text)]
    pub frames: u32,
    /// Turn the azimuth by this many degrees between timed frames (a moving view).
    #[arg(long, default_value_t = 0.0)]
    pub orbit: f32,
    /// Vulkan device: a substring of its name (default: the first usable one).
    #[arg(long)]
    pub device: Option<String>,
    /// Turn on the Khronos validation layer (fails if it is not installed).
    #[arg(long)]
    pub validation: bool,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Parses `WxH`.
pub fn parse_size(s: &str) -> Result<(u32, u32)> {
    let bad = || anyhow::anyhow!("--size `{s}`: expected WxH with positive integers, e.g. 764x793");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    );
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok((w, h))
}

/// Parses `R,G,B` in 0..1.
pub fn parse_background(s: &str) -> Result<[f32; 3]> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("--background `{s}`: expected R,G,B numbers in 0..1"))?;
    match v[..] {
        [r, g, b] if [r, g, b].iter().all(|c| (0.0..=1.0).contains(c)) => Ok([r, g, b]),
        _ => bail!("--background `{s}`: expected three numbers R,G,B in 0..1"),
    }
}

/// `--shade` of `render`: the shading (refused with a projection blend), and the
/// ghost margin it needs in the atlas.
pub(super) fn shading_for(
    args: &RenderArgs,
    bricking: &mut BrickingArgs,
) -> Result<Option<Shading>> {
    let shading = args.shade.shading(args.blend)?;
    if shading.is_some() {
        bricking.ghost_margin = 1;
    }
    Ok(shading)
}

/// The matrix turning index-space gradients into world-space normals: the inverse
/// transpose of the volume's affine (`diag(1/spacing)` for a spacing diagonal).
pub(super) fn normal_from_voxel(volume: &sparsevol::core::Volume) -> NormalMatrix {
    normal_from_affine(&volume.world_from_voxel())
}

pub fn run(args: RenderArgs) -> Result<()> {
    let (width, height) = parse_size(&args.size)?;
    // The readback image and the PNG encoder's copy.
    sparsevol::core::budget::image(width, height, 1).check(&format!("a {width}x{height} image"))?;
    anyhow::ensure!(args.slices > 0, "--slices must be at least 1");
    anyhow::ensure!(args.frames > 0, "--frames must be at least 1");
    anyhow::ensure!(
        args.orbit.is_finite(),
        "--orbit {} must be a finite number of degrees",
        args.orbit
    );
    if let Some(s) = args.slice_spacing {
        anyhow::ensure!(
            s.is_finite() && s > 0.0,
            "--slice-spacing {s} must be positive"
        );
    }
    let orbit = Orbit::parse(super::args::camera_or_default(
        args.camera.as_deref(),
        args.view.is_some(),
    ))?;
    let background = parse_background(&args.background)?;
    let ctx = Context::new(&ContextDesc {
        app_name: "sparsevol".into(),
        device_filter: args.device.clone(),
        validation: if args.validation {
            Validation::Required
        } else {
            Validation::Off
        },
    })
    .context("creating the Vulkan device")?;
    let result = if args.turntable.is_some() {
        super::turntable::render(&ctx, &args, (width, height), orbit, background)
    } else {
        render_with(&ctx, &args, (width, height), orbit, background)
    };
    let messages = ctx.validation_log().take();
    // SAFETY: `render_with` destroyed everything it made with the context.
    unsafe { ctx.destroy() };
    for m in &messages {
        eprintln!("validation: {m}");
    }
    let out = result?;
    if args.validation && !messages.is_empty() {
        bail!("{} validation messages", messages.len());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}

/// Everything that needs the device; the caller destroys the context afterwards, so
/// every error path here must release what it made (the offscreen host) first.
fn render_with(
    ctx: &Context,
    args: &RenderArgs,
    (w, h): (u32, u32),
    orbit: Orbit,
    background: [f32; 3],
) -> Result<serde_json::Value> {
    sparsevol::gpu::offscreen::check_size(ctx, w, h)?;
    let chunked = args.source.chunked()?;
    if chunked.is_some() && !args.channels.channel.is_empty() {
        bail!("--channel needs a multi-channel --input file");
    }
    let loaded = match &chunked {
        Some(c) => c.empty_loaded()?,
        None if args.source.input.is_some() => {
            let (loaded, more) = super::channels::load(&args.source, Some(&args.bricking))?;
            if let Some(stack) = args.channels.resolve(&loaded, more, &args.tf)? {
                if stack.len() > 1 {
                    return render_stack(ctx, args, (w, h), orbit, background, loaded, stack);
                }
                let tf = stack.tfs[0].clone();
                return render_loaded(ctx, args, (w, h), orbit, background, loaded, tf, None);
            }
            loaded
        }
        None => {
            if !args.channels.channel.is_empty() {
                bail!("--channel needs a multi-channel --input file");
            }
            args.source.load_for_upload(&args.bricking)?
        }
    };
    let tf = args.tf.resolve(&loaded)?;
    render_loaded(
        ctx,
        args,
        (w, h),
        orbit,
        background,
        loaded,
        tf,
        chunked.as_ref(),
    )
}

/// The camera frame (`--view`, `--view-up`) and the bricking flags for this device:
/// atlas extent within the device's 3D image limit, and the cost model bricking for
/// the frames drawn (as `stats` and `bench` do; with a slice spacing it assumes one
/// slice per cell of the diagonal).
pub(super) fn view_and_bricking(
    ctx: &Context,
    args: &RenderArgs,
    loaded: &super::source::Loaded,
) -> Result<(sparsevol::core::camera::ViewFrame, BrickingArgs)> {
    let view = super::args::view_frame(
        args.view.as_deref(),
        args.view_up.as_deref(),
        &loaded.volume,
        &loaded.name,
    )?;
    let mut bricking = args.bricking.clone();
    bricking.max_extent = bricking
        .max_extent
        .min(ctx.properties().limits.max_image_dimension3_d);
    if args.slice_spacing.is_none() {
        bricking.slices_hint = Some(args.slices);
    }
    Ok((view, bricking))
}

/// `--slices N`, or `--slice-spacing` in units of the smallest voxel spacing.
fn slicing_for(args: &RenderArgs, volume: &sparsevol::core::Volume) -> Slicing {
    let min_spacing = volume
        .spacing()
        .iter()
        .copied()
        .fold(f32::INFINITY, f32::min);
    match args.slice_spacing {
        Some(sp) => Slicing::Spacing(sp * min_spacing),
        None => Slicing::Count(args.slices),
    }
}

/// A stack of 2–4 channels: union bricks, one multi-component atlas, one still
/// (composite only; no --frames, --orbit or --turntable).
fn render_stack(
    ctx: &Context,
    args: &RenderArgs,
    (w, h): (u32, u32),
    orbit: Orbit,
    background: [f32; 3],
    loaded: super::source::Loaded,
    stack: super::channels::Stack,
) -> Result<serde_json::Value> {
    if args.blend != BlendArg::Composite {
        bail!(
            "--blend {:?}: a stack of {} channels renders with --blend composite only",
            args.blend,
            stack.len()
        );
    }
    if args.frames > 1 || args.orbit != 0.0 {
        bail!("--frames and --orbit are not supported for a stack of channels yet");
    }
    if args.shade.shade {
        bail!("--shade is not supported for a stack of channels yet (composite without lighting)");
    }
    let (view, bricking) = view_and_bricking(ctx, args, &loaded)?;
    let t = Instant::now();
    let p = super::prepare::prepare_channels(&loaded, &stack, &bricking)?;
    let prepare_ms = t.elapsed().as_secs_f64() * 1e3;
    let volume = Arc::new(loaded.volume);
    super::prepare::check_slices(&volume, &p, args.slices, args.slice_spacing)?;
    let mut volumes = vec![volume.clone()];
    volumes.extend(stack.more.iter().cloned().map(Arc::new));
    let tfs: Vec<&sparsevol::core::TransferFunction> = stack.tfs.iter().collect();
    let mut off = Offscreen::new(ctx, w, h)
        .with_context(|| format!("creating the {w}x{h} offscreen target (try a smaller --size)"))?;
    let result = (|| -> Result<_> {
        let (_, upload) = off.load_channels(ctx, &volumes, &tfs, &p.tree.bricks, &p.layout)?;
        let frame_scene = FrameScene::new(&volume, &p.tree, &p.layout);
        let slicing = slicing_for(args, &volume);
        let cam = Camera::orbit_in(frame_scene.bounds, orbit, view, w as f32 / h as f32);
        let geo = slice_frame(&frame_scene, &cam, slicing);
        let fr = off.draw(ctx, &geo, cam.view_projection(), background)?;
        let image = off.read_image(ctx)?;
        save_png(&image, &args.out)?;
        Ok((upload, fr, geo.slices))
    })();
    off.destroy(ctx);
    let (upload, fr, slices) = result?;
    Ok(json!({
        "image": args.out,
        "width": w,
        "height": h,
        "dataset": loaded.name,
        "dims": volume.dims(),
        "channels": stack.len(),
        "blend": "composite",
        "device": ctx.device_name(),
        "bricks": p.tree.bricks.len(),
        "atlas": { "count": p.layout.atlases.len(), "dims": p.layout.atlases, "bytes": p.layout.bytes() },
        "slices": slices,
        "upload_bytes": upload.bytes,
        "timings_ms": { "prepare": prepare_ms, "upload": upload.wall_ms, "draw_gpu": fr.draw_gpu_ms },
    }))
}

/// The single-channel still (or timed frames) of `loaded` under `tf`; a chunked
/// source reads only the chunks the colormap needs (`loaded` is then its empty stand-in).
#[allow(clippy::too_many_arguments)]
fn render_loaded(
    ctx: &Context,
    args: &RenderArgs,
    (w, h): (u32, u32),
    orbit: Orbit,
    background: [f32; 3],
    loaded: super::source::Loaded,
    tf: sparsevol::core::TransferFunction,
    chunked: Option<&super::lazy::Chunked>,
) -> Result<serde_json::Value> {
    let (view, mut bricking) = view_and_bricking(ctx, args, &loaded)?;
    let blend = args.blend.into();
    let shading = shading_for(args, &mut bricking)?;
    let t = Instant::now();
    // Bricks from the mode's relevance (SPEC §12); the picture uses `tf` itself.
    let relevance_tf = relevance_colormap(&tf, blend, bricking.alpha_thres);
    // Chunked inputs read only the chunks the colormap needs (super::lazy).
    let (scene, loaded, chunks) =
        super::lazy::prepare_either(chunked, loaded, relevance_tf, &bricking)?;
    let prepare_ms = t.elapsed().as_secs_f64() * 1e3;
    let volume = Arc::new(loaded.volume);
    let p = &scene.prepared;
    super::prepare::check_slices(&volume, p, args.slices, args.slice_spacing)?;

    let mut off = Offscreen::with_blend(ctx, w, h, blend)
        .with_context(|| format!("creating the {w}x{h} offscreen target (try a smaller --size)"))?;
    let frames = (|| -> Result<_> {
        let pb = spinner("uploading bricks");
        off.renderer_mut()
            .set_shading(shading.map(|s| (s, normal_from_voxel(&volume))))?;
        let (_, upload) = off.load(ctx, volume.clone(), &tf, &p.tree.bricks, &p.layout)?;
        pb.finish_and_clear();
        let frame_scene = FrameScene::new(&volume, &p.tree, &p.layout);
        let slicing = slicing_for(args, &volume);
        let camera_at = |f: u32| {
            let mut o = orbit;
            o.azimuth_deg += f as f32 * args.orbit;
            Camera::orbit_in(frame_scene.bounds, o, view, w as f32 / h as f32)
        };
        let mut frame_ms = Vec::new();
        let mut upload_bytes = Vec::new();
        let (mut slice_ms, mut draw_ms, mut geo_stats) = (Vec::new(), Vec::new(), (0, 0, 0));
        let pb = spinner("rendering");
        for f in 0..args.frames {
            let t = Instant::now();
            let cam = camera_at(f);
            let geo = slice_frame(&frame_scene, &cam, slicing);
            slice_ms.push(t.elapsed().as_secs_f64() * 1e3);
            if f == 0 {
                geo_stats = (geo.slices, geo.polygons, geo.vertices.len());
            }
            let fr = off.draw(ctx, &geo, cam.view_projection(), background)?;
            draw_ms.push(fr.draw_gpu_ms);
            upload_bytes.push(fr.upload_bytes);
            frame_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        if args.orbit != 0.0 && args.frames > 1 {
            // The PNG shows the camera that was asked for, not the last turned one.
            let cam = camera_at(0);
            let geo = slice_frame(&frame_scene, &cam, slicing);
            off.draw(ctx, &geo, cam.view_projection(), background)?;
        }
        pb.finish_and_clear();
        let mem = memory::report(ctx);
        let t = Instant::now();
        let image = off.read_image(ctx)?;
        let readback_ms = t.elapsed().as_secs_f64() * 1e3;
        save_png(&image, &args.out)?;
        Ok((
            upload,
            median(&mut slice_ms),
            median(&mut draw_ms),
            median(&mut frame_ms),
            readback_ms,
            geo_stats,
            upload_bytes,
            mem,
        ))
    })();
    off.destroy(ctx);
    let (
        upload,
        slice_ms,
        draw_ms,
        frame_ms,
        readback_ms,
        (slices, polygons, vertices),
        frame_upload_bytes,
        mem,
    ) = frames?;

    // A plain host copy of the same bytes, to put the upload throughput in scale.
    let n = upload.bytes as usize;
    let src = vec![1u8; n];
    let mut dst = vec![0u8; n];
    dst.copy_from_slice(std::hint::black_box(&src));
    let t = Instant::now();
    dst.copy_from_slice(std::hint::black_box(&src));
    let memcpy_ms = t.elapsed().as_secs_f64() * 1e3;
    std::hint::black_box(&dst);
    let memcpy_mb_s = upload.bytes as f64 / 1e3 / memcpy_ms.max(1e-6);

    let mut out = json!({
        "image": args.out,
        "width": w,
        "height": h,
        "dataset": loaded.name,
        "dims": volume.dims(),
        "method": scene.options.method,
        "blend": blend,
        "shade": shading,
        "device": ctx.device_name(),
        "bricks": p.tree.bricks.len(),
        "levels": p.tree.levels,
        "atlas": { "count": p.layout.atlases.len(), "dims": p.layout.atlases, "bytes": p.layout.bytes(), "occupancy": p.layout.occupancy(&p.tree.bricks), "ghost_margin": p.layout.margin },
        "slices": slices,
        "polygons": polygons,
        "vertices": vertices,
        "frames": args.frames,
        "upload_bytes": upload.bytes,
        "upload_regions": upload.regions,
        "orbit_deg": args.orbit,
        "upload_chunks": upload.chunks,
        "staging_peak_bytes": upload.staging_peak_bytes,
        "upload_mb_per_s": { "wall": upload.wall_mb_per_s(), "gpu": upload.gpu_mb_per_s(), "host_memcpy": memcpy_mb_s, "gather": upload.gather_mb_per_s() },
        "frame_upload_bytes": frame_upload_bytes,
        "memory": mem,
        "timings_ms": {
            "pyramid": scene.pyramid_ms,
            "prepare": prepare_ms - scene.pyramid_ms,
            "upload": upload.wall_ms,
            "upload_gpu": upload.gpu_ms,
            "gather": upload.gather_ms,
            "slice": slice_ms,
            "draw": draw_ms,
            "readback": readback_ms,
            "frame_median": frame_ms,
        },
    });
    if let Some(c) = &chunks {
        out["chunks"] = c.0.clone();
        out["peak_rss_mib"] = json!(super::prepare::peak_rss_mib());
        if !args.json {
            println!("{}", c.line());
        }
    }
    if !args.json {
        println!(
            "{} ({}x{}x{}) {} on {}: {} bricks in {} atlas(es), {:.1} MiB, occupancy {:.1} %",
            loaded.name,
            volume.dims()[0],
            volume.dims()[1],
            volume.dims()[2],
            scene.options.method,
            ctx.device_name(),
            p.tree.bricks.len(),
            p.layout.atlases.len(),
            p.layout.bytes() as f64 / (1 << 20) as f64,
            100.0 * p.layout.occupancy(&p.tree.bricks)
        );
        println!(
            "prepare {:.1} ms (pyramid {:.1} ms); upload {} bytes in {:.1} ms ({:.0} MB/s wall, {:.0} MB/s GPU; host memcpy {memcpy_mb_s:.0} MB/s)",
            prepare_ms,
            scene.pyramid_ms,
            upload.bytes,
            upload.wall_ms,
            upload.wall_mb_per_s(),
            upload.gpu_mb_per_s()
        );
        println!(
            "{slices} slices, {polygons} polygons: slicing {slice_ms:.1} ms, draw {draw_ms:.1} ms (GPU), frame {frame_ms:.1} ms (median of {}), readback {readback_ms:.1} ms",
            args.frames
        );
        let mib = |b: u64| b as f64 / (1 << 20) as f64;
        println!(
            "device memory: atlas {:.1} MiB, colormap {:.3} MiB, staging {:.1} MiB (peak {:.1} MiB while uploading), vertex {:.1} MiB, target {:.1} MiB, total {:.1} MiB",
            mib(mem.atlas),
            mib(mem.colormap),
            mib(mem.staging),
            mib(upload.staging_peak_bytes),
            mib(mem.vertex),
            mib(mem.target),
            mib(mem.total)
        );
        println!(
            "uploaded per timed frame: {} bytes in total",
            frame_upload_bytes.iter().sum::<u64>()
        );
        println!("wrote {}", args.out.display());
    }
    Ok(out)
}
