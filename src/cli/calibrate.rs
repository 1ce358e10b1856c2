//! `sparsevol calibrate`: measures the frame-cost coefficients of a device (issue 10)
//! and stores them where the bricking finds them.
//!
//! A synthetic volume is bricked into grids of different brick sizes, drawn with a few
//! slice counts and with all or half of its bricks, so that bricks, polygons and
//! fragments vary independently (and outlines with them: brick edges 5–33 make
//! polygons, outline and fragments grow as the first, second and third power of the
//! edge); a non-negative least-squares fit gives `c_brick, c_poly, c_frag, c_edge`. Every GPU frame goes through [`gpu_frame_ms`], the one
//! place that renders for the cost model.

use std::sync::Arc;

use anyhow::{Context as _, Result};
use clap::Args;
use serde_json::json;

use sparsevol::core::brick::BrickTree;
use sparsevol::core::bricking::Prepared;
use sparsevol::core::cost::{self, CostModel, FrameShape};
use sparsevol::core::frame::{FrameScene, Slicing, slice_frame};
use sparsevol::core::full::{self, BrickLimit};
use sparsevol::core::slice::spacing_for_slices;
use sparsevol::core::{
    Camera, Interpolation, Orbit, PackOptions, TransferFunction, Volume, VoxelData, pack,
};
use sparsevol::gpu::{Context, ContextDesc, Offscreen, Validation};

use super::prepare::{FRAME_SIZE, median, spinner};

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// Vulkan device: a substring of its name (default: the first usable one).
    #[arg(long)]
    pub device: Option<String>,
    /// Frames per configuration (the median is fitted).
    #[arg(long, default_value_t = 3)]
    pub frames: u32,
    /// Edge of the synthetic cube in samples.
    #[arg(long, default_value_t = 129)]
    pub size: u32,
    /// Write the coefficients here instead of the user's config directory.
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
    /// Measure and print only; write nothing.
    #[arg(long)]
    pub dry_run: bool,
}

/// One measured frame: what the model counts, and the median milliseconds.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct FrameSample {
    pub bricks: u64,
    pub polygons: u64,
    pub fragments: f64,
    /// Estimated outline pixels ([`FrameShape::edges`]).
    pub edges: f64,
    pub ms: f64,
}

/// Median wall milliseconds of `frames` frames of `prepared` seen by `cam` with slice
/// spacing `delta` (slicing on the CPU, vertex upload and draw on the device, waited
/// for), and the polygons drawn. The volume and bricks are uploaded once first.
///
/// This is the only function that renders for calibration and `bench`: it uses the
/// public headless path (`gpu::Offscreen`), so it is the one call to adapt when that
/// path moves.
pub fn gpu_frame_ms(
    ctx: &Context,
    volume: &Arc<Volume>,
    tf: &TransferFunction,
    prepared: &Prepared,
    cam: &Camera,
    delta: f32,
    frames: u32,
) -> Result<(f64, u64)> {
    let (w, h) = FRAME_SIZE;
    let mut off = Offscreen::new(ctx, w, h)?;
    let result = (|| -> Result<(f64, u64)> {
        let p = prepared;
        off.load(ctx, volume.clone(), tf, &p.tree.bricks, &p.layout)?;
        let scene = FrameScene::new(volume, &p.tree, &p.layout);
        let mut times = Vec::new();
        let mut polygons = 0;
        for _ in 0..frames.max(1) {
            let t = std::time::Instant::now();
            let geo = slice_frame(&scene, cam, Slicing::Spacing(delta));
            polygons = geo.polygons as u64;
            off.draw(ctx, &geo, cam.view_projection(), [0.0; 3])?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        Ok((median(&mut times), polygons))
    })();
    off.destroy(ctx);
    result
}

/// Opens the Vulkan device for measurements (validation off: it would be timed too).
pub fn open_device(filter: Option<String>) -> Result<Context> {
    Context::new(&ContextDesc {
        app_name: "sparsevol".into(),
        device_filter: filter,
        validation: Validation::Off,
    })
    .context("creating the Vulkan device")
}

pub fn run(args: CalibrateArgs) -> Result<()> {
    anyhow::ensure!(args.size >= 17, "--size must be at least 17");
    let ctx = open_device(args.device.clone())?;
    let device = ctx.device_name();
    let result = measure(&ctx, &args);
    // SAFETY: `measure` destroys every offscreen host it makes before it returns.
    unsafe { ctx.destroy() };
    let samples = result?;
    let rows: Vec<([f64; 4], f64)> = samples
        .iter()
        .map(|s| {
            (
                [s.bricks as f64, s.polygons as f64, s.fragments, s.edges],
                s.ms,
            )
        })
        .collect();
    let c = cost::fit(&rows).context("the measurements do not determine the coefficients")?;
    let model = CostModel {
        device: device.clone(),
        c_brick: c[0],
        c_poly: c[1],
        c_frag: c[2],
        c_edge: c[3],
        source: format!("calibrated ({} frames)", samples.len()),
    };
    if model.c_brick + model.c_poly + model.c_edge == 0.0 {
        eprintln!(
            "warning: the fit found no per-brick, per-polygon or outline cost; the bricking will favour tiny bricks (check the samples below)"
        );
    }
    let path = match &args.out {
        Some(p) => p.clone(),
        None => cost::coefficients_path()
            .context("no config directory: set XDG_CONFIG_HOME or HOME, or pass --out")?,
    };
    if !args.dry_run {
        model.save(&path)?;
    }
    let fitted: Vec<_> = samples
        .iter()
        .map(|s| {
            json!({ "sample": s,
                    "predicted_ms": model.predict(s.bricks, s.polygons, s.fragments, s.edges) })
        })
        .collect();
    println!(
        "{}",
        serde_json::to_string_pretty(&json!({
            "device": device,
            "model": model,
            "file": if args.dry_run { None } else { Some(path.display().to_string()) },
            "samples": fitted,
        }))?
    );
    Ok(())
}

/// Frames of a synthetic cube over brick grids, slice counts and coverage.
fn measure(ctx: &Context, args: &CalibrateArgs) -> Result<Vec<FrameSample>> {
    let n = args.size as usize;
    let data: Vec<u8> = (0..n * n * n)
        .map(|i| {
            let (x, y, z) = (i % n, (i / n) % n, i / (n * n));
            ((x * 7 + y * 13 + z * 3) % 200 + 40) as u8
        })
        .collect();
    let volume = Arc::new(Volume::new([n; 3], [1.0; 3], VoxelData::U8(data))?);
    // Faint and everywhere visible: every fragment is shaded and blended.
    let table = vec![[0.8, 0.7, 0.6, 0.02]; 256];
    let tf = TransferFunction::from_table((0.0, 255.0), table, Interpolation::Linear);
    let cells = [args.size - 1; 3];
    let cam = Camera::orbit(
        volume.world_bounds(),
        Orbit::default(),
        FRAME_SIZE.0 as f32 / FRAME_SIZE.1 as f32,
    );
    let pb = spinner("calibrating");
    let mut out = Vec::new();
    // Small bricks, most of them dropped: the regime bricking decides in, where the
    // per-brick and per-polygon terms are not drowned by fragments.
    for (extent, keep_every) in [
        (5u32, 64usize),
        (5, 16),
        (5, 4),
        (9, 32),
        (9, 8),
        (17, 4),
        (33, 1),
    ] {
        let limit = BrickLimit {
            max_extent: extent,
            budget_bytes: None,
            texel_bytes: 1,
        };
        let all = full::build(cells, limit);
        let tree = every_nth(&all, keep_every);
        let layout = pack::pack(&tree.bricks, PackOptions::default())?;
        let covered = tree.covered_cells();
        let area = cost::surface(tree.bricks.iter().map(|b| &b.cells));
        let prepared = Prepared {
            tree,
            layout,
            timings: Default::default(),
            amr_counters: None,
        };
        for slices in [100u32, 300] {
            let delta = spacing_for_slices(volume.world_bounds(), cam.view_dir(), slices);
            let (ms, polygons) =
                gpu_frame_ms(ctx, &volume, &tf, &prepared, &cam, delta, args.frames)?;
            let shape = FrameShape::new(cells, [1.0; 3], slices, FRAME_SIZE.0, FRAME_SIZE.1)
                .along(volume.world_bounds(), cam.view_dir());
            out.push(FrameSample {
                bricks: prepared.tree.bricks.len() as u64,
                polygons,
                fragments: shape.fragments(covered),
                edges: shape.edges(area),
                ms,
            });
        }
    }
    pb.finish_and_clear();
    Ok(out)
}

/// The tree with only every `n`-th brick kept, chained by cuts in brick order (the
/// order is not back to front for every eye, which does not matter for timing).
fn every_nth(t: &BrickTree, n: usize) -> BrickTree {
    let mut out = BrickTree {
        levels: 1,
        ..Default::default()
    };
    let keep: Vec<_> = t
        .bricks
        .iter()
        .enumerate()
        .filter(|(i, _)| i % n.max(1) == 0)
        .map(|(_, b)| b.cells)
        .collect();
    let mut prev: Option<u32> = None;
    for b in keep {
        let leaf = out.push_leaf(b);
        prev = Some(match prev {
            None => leaf,
            Some(p) => out.push(sparsevol::core::Node::Cut {
                axis: 0,
                pos: b.lo[0],
                low: p,
                high: leaf,
            }),
        });
    }
    out.root = prev;
    out
}
