//! `sparsevol calibrate`: measures the frame-cost coefficients of a device (issue 10)
//! and stores them where the bricking finds them.
//!
//! A synthetic volume is bricked into grids of different brick sizes, drawn with a few
//! slice counts, at two image sizes and with some of its bricks, so that bricks,
//! polygons, fragments and outlines vary independently (brick edges 5–33 make polygons,
//! outline and fragments grow as the first, second and third power of the edge; the
//! image size moves outlines and fragments, not polygons, see [`FRAMES`]); a
//! non-negative least-squares fit gives `c_brick, c_poly, c_frag, c_edge`. Every GPU
//! frame goes through [`interleaved_frames`], the one place that renders for the cost model.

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
    #[arg(long, default_value_t = 5)]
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

/// How a timed frame is seen: camera, slice spacing, image size.
#[derive(Clone, Copy)]
pub struct FrameView<'a> {
    pub cam: &'a Camera,
    pub delta: f32,
    pub size: (u32, u32),
}

/// The frames of one item drawn by [`interleaved_frames`].
pub struct FrameTimes {
    /// Wall milliseconds of each round's frame, in round order.
    pub ms: Vec<f64>,
    /// Polygons a frame draws.
    pub polygons: u64,
}

/// `frames` rounds, each drawing one frame of every item in turn: a brick set seen as
/// its view says (slicing on the CPU, vertex upload and draw on the device, waited for).
/// Every item's volume and bricks are uploaded first and stay resident together, so that
/// the items' frames share the machine's state as it drifts: on a shared machine a ratio
/// of two items' frames from one round is steadier than their separate medians. With
/// several items, each timed frame follows an untimed one of its own item.
///
/// This is the only function that renders for calibration and `bench`: it uses the
/// public headless path (`gpu::Offscreen`), so it is the one call to adapt when that
/// path moves.
pub fn interleaved_frames(
    ctx: &Context,
    volume: &Arc<Volume>,
    tf: &TransferFunction,
    items: &[(&Prepared, FrameView)],
    frames: u32,
) -> Result<Vec<FrameTimes>> {
    let mut hosts: Vec<Offscreen> = Vec::with_capacity(items.len());
    let result = (|| -> Result<Vec<FrameTimes>> {
        for (p, view) in items {
            let (w, h) = view.size;
            hosts.push(Offscreen::new(ctx, w, h)?);
            let off = hosts.last_mut().expect("just pushed");
            off.load(ctx, volume.clone(), tf, &p.tree.bricks, &p.layout)?;
        }
        let scenes: Vec<FrameScene> = items
            .iter()
            .map(|(p, _)| FrameScene::new(volume, &p.tree, &p.layout))
            .collect();
        let mut out: Vec<FrameTimes> = items
            .iter()
            .map(|_| FrameTimes {
                ms: Vec::new(),
                polygons: 0,
            })
            .collect();
        let draw = |off: &mut Offscreen, scene: &FrameScene, view: &FrameView| {
            let t = std::time::Instant::now();
            let geo = slice_frame(scene, view.cam, Slicing::Spacing(view.delta));
            off.draw(ctx, &geo, view.cam.view_projection(), [0.0; 3])?;
            Ok::<_, anyhow::Error>((t.elapsed().as_secs_f64() * 1e3, geo.polygons as u64))
        };
        for _ in 0..frames.max(1) {
            for (((off, scene), (_, view)), times) in
                hosts.iter_mut().zip(&scenes).zip(items).zip(&mut out)
            {
                // An untimed frame first: it brings this item's atlas back into the
                // caches, as the frame before does in a frame loop.
                if items.len() > 1 {
                    draw(off, scene, view)?;
                }
                let (ms, polygons) = draw(off, scene, view)?;
                times.ms.push(ms);
                times.polygons = polygons;
            }
        }
        Ok(out)
    })();
    // Reverse order of creation, on success and on every error path alike.
    while let Some(off) = hosts.pop() {
        off.destroy(ctx);
    }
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

/// Slice counts and image sizes each brick set is drawn with. The slice count moves
/// every term but the per-brick one; the half-size image keeps the polygons, halves the
/// outline pixels and quarters the fragments. Without it polygons and outlines grew
/// together with the brick edge and the fit traded one for the other from run to run:
/// ten `calibrate --frames 5` on lavapipe bricked vessels into 7034–9108 bricks with
/// it, four into 4357–9646 without.
const FRAMES: [(u32, (u32, u32)); 3] = [
    (100, FRAME_SIZE),
    (300, FRAME_SIZE),
    (300, (FRAME_SIZE.0 / 2, FRAME_SIZE.1 / 2)),
];

/// The calibration scene: a synthetic cube, a faint colormap, the camera, and the brick
/// sets drawn.
struct Design {
    volume: Arc<Volume>,
    tf: TransferFunction,
    cam: Camera,
    sets: Vec<Prepared>,
}

/// The design over a cube of `size` samples a side: grids of bricks of edge 5–33, some
/// of them dropped.
fn design(size: u32) -> Result<Design> {
    let n = size as usize;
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
    let cam = Camera::orbit(
        volume.world_bounds(),
        Orbit::default(),
        FRAME_SIZE.0 as f32 / FRAME_SIZE.1 as f32,
    );
    let mut sets = Vec::new();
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
        let tree = every_nth(&full::build([size - 1; 3], limit), keep_every);
        let layout = pack::pack(&tree.bricks, PackOptions::default())?;
        sets.push(Prepared {
            tree,
            layout,
            timings: Default::default(),
            amr_counters: None,
        });
    }
    Ok(Design {
        volume,
        tf,
        cam,
        sets,
    })
}

impl Design {
    /// How brick set `set` is seen with `slices` slices at `size`, and what the model
    /// counts of that frame (`ms` left 0): polygons from the CPU slicing every frame
    /// runs.
    fn frame(&self, set: usize, slices: u32, size: (u32, u32)) -> (FrameView<'_>, FrameSample) {
        let bounds = self.volume.world_bounds();
        let delta = spacing_for_slices(bounds, self.cam.view_dir(), slices);
        let p = &self.sets[set];
        let scene = FrameScene::new(&self.volume, &p.tree, &p.layout);
        let polygons = slice_frame(&scene, &self.cam, Slicing::Spacing(delta)).polygons as u64;
        let cells = self.volume.cell_dims().map(|n| n as u32);
        let shape = FrameShape::new(cells, [1.0; 3], slices, size.0, size.1)
            .along(bounds, self.cam.view_dir());
        let area = cost::surface(p.tree.bricks.iter().map(|b| &b.cells));
        let view = FrameView {
            cam: &self.cam,
            delta,
            size,
        };
        let sample = FrameSample {
            bricks: p.tree.bricks.len() as u64,
            polygons,
            fragments: shape.fragments(p.tree.covered_cells()),
            edges: shape.edges(area),
            ms: 0.0,
        };
        (view, sample)
    }

    /// Every frame of the design: each brick set at each of [`FRAMES`].
    fn frames(&self) -> impl Iterator<Item = (FrameView<'_>, FrameSample, usize)> + '_ {
        (0..self.sets.len()).flat_map(move |set| {
            FRAMES.into_iter().map(move |(slices, size)| {
                let (view, sample) = self.frame(set, slices, size);
                (view, sample, set)
            })
        })
    }
}

/// The design's frames timed on the device.
fn measure(ctx: &Context, args: &CalibrateArgs) -> Result<Vec<FrameSample>> {
    let d = design(args.size)?;
    let pb = spinner("calibrating");
    // One configuration after another, each its frames in a row: interleaving all 21
    // in rounds (as `bench` does) gave no steadier coefficients in three runs each
    // (c_brick 0.8e-3..3.5e-3 against 0..4.5e-3 ms; c_frag 1.02e-5..1.36e-5 against
    // 1.08e-5..1.12e-5) and took twice as long.
    let mut out = Vec::new();
    for (view, mut sample, set) in d.frames() {
        let item = [(&d.sets[set], view)];
        let mut t = interleaved_frames(ctx, &d.volume, &d.tf, &item, args.frames)?;
        let mut t = t.pop().context("no frame was drawn")?;
        sample.ms = median(&mut t.ms);
        out.push(sample);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The design determines every coefficient: frames made from known ones, each with
    /// up to ±5 % noise, fit back within 50 % in 100 trials (worst seen: c_brick 27 %,
    /// c_poly 23 %, c_frag 8 %, c_edge 37 %). Without the half-size frames c_poly and
    /// c_edge came back up to 98 % and 68 % off: polygons and outlines grew together.
    #[test]
    fn the_design_separates_the_four_terms_under_noise() {
        let d = design(129).unwrap();
        let x: Vec<[f64; 4]> = d
            .frames()
            .map(|(_, s, _)| [s.bricks as f64, s.polygons as f64, s.fragments, s.edges])
            .collect();
        assert_eq!(x.len(), 21);
        let truth = [4e-3, 1e-3, 1.4e-5, 3e-5];
        let mut s = 17u64;
        let mut noise = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.1
        };
        let mut worst = [0f64; 4];
        for _ in 0..100 {
            let samples: Vec<([f64; 4], f64)> = x
                .iter()
                .map(|x| {
                    let ms: f64 = (0..4).map(|i| truth[i] * x[i]).sum();
                    (*x, ms * (1.0 + noise()))
                })
                .collect();
            let c = cost::fit(&samples).unwrap();
            for i in 0..4 {
                worst[i] = worst[i].max((c[i] / truth[i] - 1.0).abs());
            }
        }
        assert!(
            worst.iter().all(|&e| e < 0.5),
            "worst relative errors {worst:?}"
        );
        assert!(worst[2] < 0.15, "c_frag: {worst:?}");
    }
}
