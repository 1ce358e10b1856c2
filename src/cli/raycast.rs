//! `sparsevol raycast`: the software ray caster, in standard or adaptive mode, or both
//! (`--compare`, the seed's Table 4.1 row).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::json;

use sparsevol::core::camera::{Camera, Orbit};
use sparsevol::core::metrics;
use sparsevol::core::raycast::{Mode, Occupancy, RenderOptions, Rendered, Scene};

use super::args;
use super::channels::{self, ChannelArgs};
use super::prepare::{self, BrickingArgs};
use super::source::{SourceArgs, TfArgs};

/// Flags of `sparsevol raycast`.
#[derive(Args, Debug, Clone)]
pub struct RaycastArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    #[command(flatten)]
    pub tf: TfArgs,
    #[command(flatten)]
    pub channels: ChannelArgs,
    /// Bricking for --skip (the GPU path's flags and defaults).
    #[command(flatten)]
    pub bricking: BrickingArgs,
    /// Integration: standard (uniform trapezoid steps) or adaptive (error-controlled).
    #[arg(long, default_value = "adaptive", value_parser = ["standard", "adaptive"])]
    pub mode: String,
    /// Adaptive mode: relative tolerance of the global error.
    #[arg(long, default_value_t = 1e-2, value_parser = args::ctol, value_name = args::CTOL.text)]
    pub ctol: f64,
    /// Standard mode: step in voxels (units of the smallest spacing).
    #[arg(long, default_value_t = 0.5, value_parser = args::step, value_name = args::STEP.text)]
    pub step: f32,
    /// Adaptive mode: interval length of the initial discretisation, in voxels.
    #[arg(long, default_value_t = 4.0, value_parser = args::step, value_name = args::STEP.text)]
    pub initial_step: f32,
    /// Early ray termination below this accumulated transparency (0: off).
    #[arg(
        long,
        default_value_t = 1e-2,
        value_parser = args::early_termination,
        value_name = args::EARLY_TERMINATION.text
    )]
    pub early_termination: f64,
    /// Adaptive mode: most bisections of one initial interval.
    #[arg(long, default_value_t = 12, value_parser = args::max_depth, value_name = args::MAX_DEPTH.text)]
    pub max_depth: u8,
    /// Image size WxH.
    #[arg(long, default_value = "400x400", value_parser = args::size, value_name = args::SIZE_TEXT)]
    pub size: String,
    /// Orbit camera AZ,EL,DIST (degrees, degrees, multiples of the bounds' diagonal);
    /// default 30,20,1.6, or 0,0,1.6 with --view (straight from that side).
    #[arg(
        long,
        allow_hyphen_values = true,
        value_parser = args::camera,
        value_name = args::CAMERA_TEXT
    )]
    pub camera: Option<String>,
    /// The world direction shown as up; the orbit turns about it (default +y).
    #[arg(long = "view-up", allow_hyphen_values = true, conflicts_with = "view", value_parser = args::view_up, value_name = args::VIEW_UP_TEXT)]
    pub view_up: Option<String>,
    /// Look from this side of a volume in a named anatomical space (NIfTI sform/qform,
    /// NRRD `space`, MetaImage); up is superior (anterior for superior/inferior).
    #[arg(long, value_parser = args::view, value_name = args::VIEW_TEXT)]
    pub view: Option<String>,
    /// Background colour R,G,B in 0..1.
    #[arg(long, default_value = "0,0,0", value_parser = args::background, value_name = args::RGB_TEXT)]
    pub background: String,
    /// Write the image as PNG (with --compare: the adaptive image here and the standard
    /// one next to it as NAME-standard.png).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Render in both modes and print fps, reduction of evaluations and PSNR.
    #[arg(long)]
    pub compare: bool,
    /// Render each mode this many times and report the median times.
    #[arg(long, default_value_t = 1, value_parser = args::repeat, value_name = args::REPEAT.text)]
    pub repeat: u32,
    /// With --compare: also render a standard reference with this step (voxels) and no
    /// early termination, and report each mode's PSNR against it.
    #[arg(long, value_parser = args::step, value_name = args::STEP.text)]
    pub reference_step: Option<f32>,
    /// Compare the rendered image (the adaptive one with --compare) with this PNG and
    /// report PSNR and SSIM (e.g. a GPU rendering, or a rendering without --skip).
    #[arg(long)]
    pub against: Option<PathBuf>,
    /// Skip empty space through the bricks of the colormap (AMR by default; see
    /// --method, --alpha-thres: cells below the relevance threshold are skipped too, as
    /// the GPU path drops them; --alpha-thres 0 makes skipping exact). A chunked source
    /// (OME-Zarr, sparse-tubes) is then read lazily: only the chunks the bricks need.
    #[arg(long)]
    pub skip: bool,
    /// How samples along a ray become a pixel (MIP / minIP sample every --step voxels
    /// in either --mode; with --skip the bricks follow the mode's relevance).
    #[arg(long, value_enum, default_value_t = args::BlendArg::Composite)]
    pub blend: args::BlendArg,
    #[command(flatten)]
    pub shade: args::ShadeArgs,
    /// With --skip: edge of the occupancy blocks in cells.
    #[arg(long, default_value_t = 4, value_parser = args::skip_block, value_name = args::SKIP_BLOCK.text)]
    pub skip_block: u32,
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    args::parse_size(s).map_err(|e| anyhow::anyhow!("--size {e}"))
}

fn parse_rgb(s: &str) -> Result<[f32; 3]> {
    args::parse_rgb(s).map_err(|e| anyhow::anyhow!("--background {e}"))
}

fn progress_bar(total: u64, label: &str) -> ProgressBar {
    let pb = ProgressBar::new(total);
    if std::io::stderr().is_terminal() {
        if let Ok(style) =
            ProgressStyle::with_template("{prefix:>9} [{bar:40}] {percent:>3}% {elapsed}")
        {
            pb.set_style(style.progress_chars("=> "));
        }
        pb.set_prefix(label.to_string());
    } else {
        pb.set_draw_target(ProgressDrawTarget::hidden());
    }
    pb
}

/// CPU time of this process (all threads) in milliseconds, from `/proc/self/stat`
/// (Linux; `USER_HZ` is 100 there by ABI); `None` elsewhere.
fn cpu_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14, 15.
    let rest = &stat[stat.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks as f64 * 10.0)
}

/// A rendering and the CPU time it took (all threads; contention-free cost). With
/// `repeat > 1` it renders that many times and keeps the median wall and CPU times
/// (benchmarks on a shared machine); the image is the same every time.
fn render(scene: &Scene, opts: &RenderOptions, repeat: u32) -> Result<(Rendered, Option<f64>)> {
    let repeat = repeat.max(1);
    let pb = progress_bar(
        repeat as u64 * scene.width as u64 * scene.height as u64,
        &opts.mode.to_string(),
    );
    let tick = |n: u64| pb.inc(n);
    let mut walls = Vec::new();
    let mut cpus = Vec::new();
    let mut last = None;
    for _ in 0..repeat {
        let cpu0 = cpu_ms();
        let r = scene.render(opts, Some(&tick))?;
        if let Some(c) = cpu_ms().zip(cpu0).map(|(b, a)| b - a) {
            cpus.push(c);
        }
        walls.push(r.stats.ms);
        last = Some(r);
    }
    pb.finish_and_clear();
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut r = last.context("no rendering")?;
    r.stats.ms = median(&mut walls);
    let cpu = (cpus.len() == repeat as usize).then(|| median(&mut cpus));
    Ok((r, cpu))
}

/// Writes the image as PNG, atomically (a failed write leaves no partial file).
fn save(r: &Rendered, path: &Path) -> Result<()> {
    Ok(sparsevol::core::output::save_png(
        &r.image.to_rgba8(),
        path,
    )?)
}

fn summary(
    (r, cpu): &(Rendered, Option<f64>),
    opts: &RenderOptions,
    image: Option<&Path>,
) -> serde_json::Value {
    let s = &r.stats;
    json!({
        "mode": opts.mode,
        "width": r.image.width,
        "height": r.image.height,
        "evaluations": s.evaluations,
        "evaluations_per_ray": s.evaluations_per_ray(),
        "ms": s.ms,
        "fps": 1e3 / s.ms.max(1e-9),
        "cpu_ms": cpu,
        "image": image.map(|p| p.display().to_string()),
        "options": opts,
        "stats": s,
    })
}

/// PSNR and SSIM of `image` against the PNG at `path`.
fn against(image: &image::RgbaImage, path: &Path) -> Result<serde_json::Value> {
    let other = image::open(path)
        .with_context(|| format!("reading {}", path.display()))?
        .to_rgba8();
    Ok(json!({
        "file": path.display().to_string(),
        "psnr_db": metrics::psnr(image, &other)?,
        "ssim": metrics::ssim(image, &other)?,
    }))
}

/// Runs `sparsevol raycast`.
pub fn run(args: &RaycastArgs) -> Result<()> {
    let (width, height) = parse_size(&args.size)?;
    let orbit = Orbit::parse(args::camera_or_default(
        args.camera.as_deref(),
        args.view.is_some(),
    ))?;
    let background = parse_rgb(&args.background)?;
    // The f32 RGBA image, its RGBA8 copy, and (with --compare) a second mode's pair.
    sparsevol::core::budget::image(width, height, if args.compare { 12 } else { 6 })
        .check(&format!("a {width}x{height} image"))?;
    let t = Instant::now();
    // With --skip a chunked source reads only the chunks the bricks need (rays sample
    // inside the bricks alone); without it every sample may be read: loaded whole.
    let chunked = if args.skip {
        args.source.chunked()?
    } else {
        None
    };
    if chunked.is_some() && !args.channels.channel.is_empty() {
        anyhow::bail!("--channel needs a multi-channel --input file");
    }
    let (loaded, more) = match &chunked {
        Some(c) => (c.empty_loaded()?, Vec::new()),
        None if args.source.input.is_some() => {
            channels::load(&args.source, args.skip.then_some(&args.bricking))?
        }
        None if args.skip => (args.source.load_for_bricking(&args.bricking)?, Vec::new()),
        None => (args.source.load()?, Vec::new()),
    };
    let mut load_ms = t.elapsed().as_secs_f64() * 1e3;
    let stack = match chunked {
        Some(_) => None,
        None => args.channels.resolve(&loaded, more, &args.tf)?,
    };
    if let Some(s) = stack.as_ref().filter(|s| s.len() > 1)
        && args.blend != args::BlendArg::Composite
    {
        anyhow::bail!(
            "--blend {:?}: a stack of {} channels renders with --blend composite only",
            args.blend,
            s.len()
        );
    }
    let tf = match &stack {
        Some(s) => s.tfs[0].clone(),
        None => args.tf.resolve(&loaded)?,
    };
    let mut skip_info = serde_json::Value::Null;
    let mut chunks = None;
    let (occupancy, loaded) = if args.skip {
        let t = Instant::now();
        let relevance_tf = sparsevol::core::blend::relevance_colormap(
            &tf,
            args.blend.into(),
            args.bricking.alpha_thres,
        );
        let (prepared, loaded) = match stack.as_ref().filter(|s| s.len() > 1) {
            Some(s) => (
                prepare::prepare_channels(&loaded, s, &args.bricking)?,
                loaded,
            ),
            None => {
                // A chunked source comes back chunk-backed, holding what the bricks read.
                let (scene, loaded, report) = super::lazy::prepare_either(
                    chunked.as_ref(),
                    loaded,
                    relevance_tf,
                    &args.bricking,
                )?;
                chunks = report;
                (scene.prepared, loaded)
            }
        };
        let bricks = &prepared.tree.bricks;
        let cells = loaded.volume.cell_dims();
        let occ = Occupancy::from_bricks(bricks, cells, args.skip_block);
        skip_info = json!({
            "method": args.bricking.method,
            "alpha_thres": args.bricking.alpha_thres,
            "bricks": occ.brick_count(),
            "block": occ.block(),
            "occupied_fraction": occ.occupied_fraction(),
            "prepare_ms": t.elapsed().as_secs_f64() * 1e3,
        });
        (Some(occ), loaded)
    } else {
        (None, loaded)
    };
    if let Some(c) = &chunks {
        load_ms += c.0["load_ms"].as_f64().unwrap_or(0.0);
    }
    let volume = &loaded.volume;
    let view = args::view_frame(
        args.view.as_deref(),
        args.view_up.as_deref(),
        volume,
        &loaded.name,
    )?;
    let camera = Camera::orbit_in(
        volume.world_bounds(),
        orbit,
        view,
        width as f32 / height as f32,
    );
    let layers = stack.as_ref().map(|s| s.layers()).unwrap_or_default();
    let mut scene = Scene::new(volume, &tf, camera, width, height).with_channels(&layers);
    if let Some(occ) = &occupancy {
        scene = scene.with_skip(occ);
    }
    let base = RenderOptions {
        mode: Mode::parse(&args.mode)?,
        step: args.step,
        initial_step: args.initial_step,
        ctol: args.ctol,
        min_transparency: args.early_termination,
        max_depth: args.max_depth,
        background,
        blend: args.blend.into(),
        shade: args.shade.shading(args.blend)?,
        ..RenderOptions::default()
    };
    base.validate()?;

    if !args.compare {
        let rc = render(&scene, &base, args.repeat)?;
        let r = &rc.0;
        if let Some(path) = &args.out {
            save(r, path)?;
        }
        let vs = match &args.against {
            Some(p) => against(&r.image.to_rgba8(), p)?,
            None => serde_json::Value::Null,
        };
        if args.json {
            let mut v = summary(&rc, &base, args.out.as_deref());
            v["against"] = vs;
            v["dataset"] = json!(loaded.name);
            v["dims"] = json!(volume.dims());
            v["channels"] = json!(stack.as_ref().map_or(1, |s| s.len()));
            v["load_ms"] = json!(load_ms);
            v["skip"] = skip_info;
            v["chunks"] = chunks.map_or(serde_json::Value::Null, |c| c.0);
            println!("{v}");
        } else {
            let s = &r.stats;
            println!(
                "{} {}x{} {}: {:.1} ms ({:.3} fps), {} evaluations ({:.1} per ray)",
                loaded.name,
                width,
                height,
                base.mode,
                s.ms,
                1e3 / s.ms.max(1e-9),
                s.evaluations,
                s.evaluations_per_ray()
            );
            if !vs.is_null() {
                println!("against {vs}");
            }
            if let Some(c) = &chunks {
                println!("{}", c.line());
            }
        }
        return Ok(());
    }

    let std_opts = RenderOptions {
        mode: Mode::Standard,
        ..base
    };
    let ada_opts = RenderOptions {
        mode: Mode::Adaptive,
        ..base
    };
    let standard_c = render(&scene, &std_opts, args.repeat)?;
    let adaptive_c = render(&scene, &ada_opts, args.repeat)?;
    let (standard, adaptive) = (&standard_c.0, &adaptive_c.0);
    let (a8, s8) = (adaptive.image.to_rgba8(), standard.image.to_rgba8());
    let psnr = metrics::psnr(&a8, &s8)?;
    let ssim = metrics::ssim(&a8, &s8)?;
    let reduction =
        1.0 - adaptive.stats.evaluations as f64 / standard.stats.evaluations.max(1) as f64;
    let (fps_s, fps_a) = (1e3 / standard.stats.ms, 1e3 / adaptive.stats.ms);
    let vs = match &args.against {
        Some(p) => against(&a8, p)?,
        None => serde_json::Value::Null,
    };
    let mut vs_reference = serde_json::Value::Null;
    if let Some(step) = args.reference_step {
        let ref_opts = RenderOptions {
            mode: Mode::Standard,
            step,
            min_transparency: 0.0,
            ..base
        };
        let (reference, _) = render(&scene, &ref_opts, 1)?;
        let r8 = reference.image.to_rgba8();
        vs_reference = json!({
            "step": step,
            "ms": reference.stats.ms,
            "evaluations": reference.stats.evaluations,
            "psnr_standard_db": metrics::psnr(&s8, &r8)?,
            "psnr_adaptive_db": metrics::psnr(&a8, &r8)?,
        });
    }
    let std_path = args.out.as_ref().map(|p| {
        let stem = p
            .file_stem()
            .map_or("raycast".into(), |s| s.to_string_lossy());
        p.with_file_name(format!("{stem}-standard.png"))
    });
    if let (Some(a), Some(s)) = (&args.out, &std_path) {
        save(adaptive, a)?;
        save(standard, s)?;
    }
    if args.json {
        let v = json!({
            "mode": "compare",
            "dataset": loaded.name,
            "dims": volume.dims(),
            "width": width,
            "height": height,
            "load_ms": load_ms,
            "standard": summary(&standard_c, &std_opts, std_path.as_deref()),
            "adaptive": summary(&adaptive_c, &ada_opts, args.out.as_deref()),
            "fps_standard": fps_s,
            "fps_adaptive": fps_a,
            "speedup": fps_a / fps_s,
            "cpu_speedup": standard_c.1.zip(adaptive_c.1).map(|(s, a)| s / a.max(1e-9)),
            "reduction_of_evaluations": reduction,
            "psnr_db": psnr,
            "ssim": ssim,
            "reference": vs_reference,
            "against": vs,
            "skip": skip_info,
            "chunks": chunks.as_ref().map_or(serde_json::Value::Null, |c| c.0.clone()),
        });
        println!("{v}");
    } else {
        println!(
            "| data set | dims | fps standard | fps adaptive | reduction of evaluations | PSNR |"
        );
        println!("|---|---|---|---|---|---|");
        let d = volume.dims();
        println!(
            "| {} | {}×{}×{} | {:.3} | {:.3} | {:.1} % | {:.1} dB |",
            loaded.name,
            d[0],
            d[1],
            d[2],
            fps_s,
            fps_a,
            100.0 * reduction,
            psnr
        );
        println!(
            "evaluations per ray: standard {:.1}, adaptive {:.1}; speed-up {:.2}×; SSIM {:.4}",
            standard.stats.evaluations_per_ray(),
            adaptive.stats.evaluations_per_ray(),
            fps_a / fps_s,
            ssim
        );
        if !vs_reference.is_null() {
            println!(
                "against a standard reference at step {:.3}: standard {:.1} dB, adaptive {:.1} dB",
                vs_reference["step"].as_f64().unwrap_or(f64::NAN),
                vs_reference["psnr_standard_db"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
                vs_reference["psnr_adaptive_db"]
                    .as_f64()
                    .unwrap_or(f64::NAN)
            );
        }
        if !skip_info.is_null() {
            println!("skip: {skip_info}");
        }
        if let Some(c) = &chunks {
            println!("{}", c.line());
        }
        if !vs.is_null() {
            println!("adaptive against {vs}");
        }
        if let (Some(cs), Some(ca)) = (standard_c.1, adaptive_c.1) {
            println!(
                "CPU time: standard {cs:.0} ms, adaptive {ca:.0} ms ({:.2}× less); wall: standard {:.0} ms, adaptive {:.0} ms",
                cs / ca.max(1e-9),
                standard.stats.ms,
                adaptive.stats.ms
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_and_background_parse_or_explain() {
        assert_eq!(parse_size("400x300").unwrap(), (400, 300));
        assert!(parse_size("400").is_err());
        assert!(parse_size("0x10").is_err());
        assert!(parse_size("axb").is_err());
        assert_eq!(parse_rgb("0, 0.5,1").unwrap(), [0.0, 0.5, 1.0]);
        assert!(parse_rgb("0,2,0").is_err());
        assert!(parse_rgb("0,0").is_err());
    }
}
