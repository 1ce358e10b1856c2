//! The bricking flags shared by `stats` and `render`, and the CPU preparation they both
//! run: pyramid, colormap, relevance, bricks, atlas layout.

use std::io::IsTerminal;
use std::time::Instant;

use anyhow::Result;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use sparsevol::core::amr::AmrOptions;
use sparsevol::core::bricking::{self, BrickingOptions, Method, Prepared};
use sparsevol::core::frame::{FrameScene, Slicing, slice_frame};
use sparsevol::core::octree::OctreeOptions;
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::{Camera, PackOptions, SliceGeometry, TransferFunction, Volume};

use super::source::Loaded;

/// Bricking and packing knobs.
#[derive(Args, Debug, Clone)]
pub struct BrickingArgs {
    /// Bricking strategy: amr, octree or full.
    #[arg(long, default_value = "amr")]
    pub method: Method,
    /// Opacity threshold of relevance.
    #[arg(long, default_value_t = 0.03)]
    pub alpha_thres: f32,
    /// AMR: accept a box when tagged/total cells reaches this.
    #[arg(long, default_value_t = 0.85)]
    pub efficiency: f32,
    /// AMR: minimum extent of a box created by a cut, and of the coarsest pyramid level.
    #[arg(long, default_value_t = 8)]
    pub min_extent: u32,
    /// Octree: leaf block edge in cells (power of two).
    #[arg(long, default_value_t = 16)]
    pub leaf_size: u32,
    /// Octree: merge leaves covering at least this fraction of their parent.
    #[arg(long, default_value_t = 1.0)]
    pub merge_ratio: f32,
    /// Round atlas heights up to powers of two.
    #[arg(long)]
    pub pow2: bool,
    /// Largest atlas extent per axis (the device's maxImageDimension3D).
    #[arg(long, default_value_t = 4096)]
    pub max_extent: u32,
    /// Largest bytes of one atlas, in MiB.
    #[arg(long)]
    pub budget_mib: Option<u64>,
}

impl BrickingArgs {
    /// The library options for a volume with `texel_bytes` per texel.
    pub fn options(&self, texel_bytes: u32) -> Result<BrickingOptions> {
        anyhow::ensure!(
            self.alpha_thres.is_finite() && (0.0..1.0).contains(&self.alpha_thres),
            "--alpha-thres {} must lie in [0, 1)",
            self.alpha_thres
        );
        anyhow::ensure!(
            self.efficiency.is_finite() && self.efficiency > 0.0 && self.efficiency <= 1.0,
            "--efficiency {} must lie in (0, 1]",
            self.efficiency
        );
        anyhow::ensure!(self.min_extent >= 1, "--min-extent must be at least 1");
        anyhow::ensure!(self.max_extent >= 2, "--max-extent must be at least 2");
        Ok(BrickingOptions {
            method: self.method,
            alpha_thres: self.alpha_thres,
            amr: AmrOptions {
                efficiency: self.efficiency,
                min_extent: self.min_extent,
            },
            octree: OctreeOptions {
                leaf_size: self.leaf_size,
                merge_ratio: self.merge_ratio,
            },
            pack: PackOptions {
                max_extent: self.max_extent,
                budget_bytes: self.budget_mib.map(|m| m << 20),
                pow2: self.pow2,
                texel_bytes,
            },
        })
    }
}

/// A spinner on stderr when it is a terminal; hidden otherwise.
pub fn spinner(msg: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new_spinner().with_message(msg.to_string());
    pb.set_style(
        ProgressStyle::with_template("{spinner} {msg} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    pb.enable_steady_tick(std::time::Duration::from_millis(100));
    pb
}

/// Everything the CPU prepares before slicing.
pub struct Scene {
    pub pyramid: Pyramid,
    pub pyramid_ms: f64,
    pub tf: TransferFunction,
    pub options: BrickingOptions,
    pub prepared: Prepared,
}

/// Builds the pyramid (once) and prepares bricks and atlas layout for `tf`.
///
/// With `repeat > 1` the pyramid and the colormap-change path run that many times and
/// the median timings are kept (benchmarks on a shared machine).
pub fn prepare(
    loaded: &Loaded,
    tf: TransferFunction,
    args: &BrickingArgs,
    repeat: u32,
) -> Result<Scene> {
    let volume = &loaded.volume;
    let options = args.options(volume.voxel_type().texel_size() as u32)?;
    let pb = spinner("building min/max pyramid");
    let pyr_opts = PyramidOptions {
        min_extent: args.min_extent,
        ..Default::default()
    };
    let (pyramid, pyramid_ms) = timed_pyramid(volume, pyr_opts, repeat)?;
    pb.finish_and_clear();
    let pb = spinner("relevance, clustering, packing");
    let prepared = median_prepare(volume, &pyramid, &tf, &options, repeat)?;
    pb.finish_and_clear();
    Ok(Scene {
        pyramid,
        pyramid_ms,
        tf,
        options,
        prepared,
    })
}

/// Builds the pyramid `repeat` times (at least once); the pyramid and the median ms.
pub fn timed_pyramid(volume: &Volume, opts: PyramidOptions, repeat: u32) -> Result<(Pyramid, f64)> {
    let mut times = Vec::new();
    let mut pyramid = None;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        pyramid = Some(Pyramid::build(volume, opts, &|_, _| {})?);
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let pyramid = pyramid.ok_or_else(|| anyhow::anyhow!("no pyramid built"))?;
    Ok((pyramid, median(&mut times)))
}

/// Runs the colormap-change path `repeat` times (at least once) and keeps the run whose
/// total time is the median.
pub fn median_prepare(
    volume: &Volume,
    pyramid: &Pyramid,
    tf: &TransferFunction,
    options: &BrickingOptions,
    repeat: u32,
) -> Result<Prepared> {
    let mut runs = Vec::new();
    for _ in 0..repeat.max(1) {
        runs.push(bricking::prepare(volume, pyramid, tf, options)?);
    }
    runs.sort_by(|a, b| a.timings.total().total_cmp(&b.timings.total()));
    Ok(runs.swap_remove(runs.len() / 2))
}

/// Orders and slices `prepared` for `cam` `repeat` times (at least once); the geometry
/// and the median ms of order + slicing.
pub fn timed_slicing(
    prepared: &Prepared,
    volume: &Volume,
    cam: &Camera,
    delta: f32,
    repeat: u32,
) -> (SliceGeometry, f64) {
    let scene = FrameScene {
        tree: &prepared.tree,
        layout: &prepared.layout,
        voxel_spacing: volume.spacing(),
        bounds: volume.world_bounds(),
        drawable: None,
    };
    let mut times = Vec::new();
    let mut geo = SliceGeometry::default();
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        geo = slice_frame(&scene, cam, Slicing::Spacing(delta));
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    (geo, median(&mut times))
}

/// Median of a non-empty sample (sorted in place).
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() { 0.0 } else { v[v.len() / 2] }
}
