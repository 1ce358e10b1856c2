//! The bricking flags shared by `stats` and `render`, and the CPU preparation they both
//! run: pyramid, colormap, relevance, bricks, atlas layout.

use std::io::IsTerminal;
use std::time::Instant;

use anyhow::Result;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use sparsevol::core::amr::AmrOptions;
use sparsevol::core::bricking::{self, BrickingOptions, Method, Prepared};
use sparsevol::core::cost::{self, CostModel, FrameShape};
use sparsevol::core::frame::{FrameScene, Slicing, count_frame};
use sparsevol::core::octree::OctreeOptions;
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::slice::SliceCounts;
use sparsevol::core::{Camera, PackOptions, TransferFunction, Volume};

use super::args;
use super::source::Loaded;

/// Bricking and packing knobs.
#[derive(Args, Debug, Clone)]
pub struct BrickingArgs {
    /// Bricking strategy: amr, octree or full.
    #[arg(long, default_value = "amr")]
    pub method: Method,
    /// Opacity threshold of relevance.
    #[arg(long, default_value_t = 0.03, value_parser = args::alpha_thres, value_name = args::ALPHA_THRES.text)]
    pub alpha_thres: f32,
    /// AMR: accept a box when tagged/total cells reaches this (the seed's rule, default
    /// 0.85). Given (or with --min-extent), the frame-cost model is off.
    #[arg(long, value_parser = args::efficiency, value_name = args::EFFICIENCY.text)]
    pub efficiency: Option<f32>,
    /// AMR: minimum extent of a box created by a cut, and of the coarsest pyramid level
    /// (the seed's rule, default 8). Given (or with --efficiency), the cost model is off.
    #[arg(long, value_parser = args::min_extent, value_name = args::MIN_EXTENT.text)]
    pub min_extent: Option<u32>,
    /// AMR: the device whose frame-cost coefficients drive the bricking (an entry of
    /// the `sparsevol calibrate` file); default: the file's first entry, else the
    /// built-in lavapipe defaults.
    #[arg(long)]
    pub cost_device: Option<String>,
    /// Octree: leaf block edge in cells (power of two).
    #[arg(long, default_value_t = 16, value_parser = args::leaf_size, value_name = args::LEAF_SIZE.text)]
    pub leaf_size: u32,
    /// Octree: merge leaves covering at least this fraction of their parent.
    #[arg(long, default_value_t = 1.0, value_parser = args::merge_ratio, value_name = args::MERGE_RATIO.text)]
    pub merge_ratio: f32,
    /// Round atlas heights up to powers of two.
    #[arg(long)]
    pub pow2: bool,
    /// Largest atlas extent per axis (the device's maxImageDimension3D).
    #[arg(long, default_value_t = 4096, value_parser = args::max_extent, value_name = args::MAX_EXTENT.text)]
    pub max_extent: u32,
    /// Largest bytes of one atlas, in MiB.
    #[arg(long, value_parser = args::budget_mib, value_name = args::BUDGET_MIB.text)]
    pub budget_mib: Option<u64>,
    /// Slices per frame the cost model assumes (set by the command from its --slices;
    /// unset: one slice per cell of the diagonal).
    #[arg(skip)]
    pub slices_hint: Option<u32>,
    /// Ghost texels around each brick in the atlas (set to 1 by `--shade`).
    #[arg(skip)]
    pub ghost_margin: u32,
}

/// Minimum cut extent of cost-model clustering: the cost decides box sizes, `m` only
/// keeps signature clustering from cutting slivers.
pub const COST_MIN_EXTENT: u32 = 4;

/// Image size of the seed's tables, which the cost model assumes.
pub const FRAME_SIZE: (u32, u32) = (764, 793);

impl BrickingArgs {
    /// True when the seed's η / m rule was asked for explicitly.
    pub fn seed_rule(&self) -> bool {
        self.efficiency.is_some() || self.min_extent.is_some()
    }

    /// The pyramid these flags build (its coarsest level stops at the minimum extent).
    pub fn pyramid_options(&self) -> PyramidOptions {
        PyramidOptions {
            min_extent: self.min_extent.unwrap_or(8),
            ..Default::default()
        }
    }

    /// The cost model these flags select.
    pub fn cost_model(&self) -> CostModel {
        let stored = cost::coefficients_path().and_then(|p| CostModel::load(&p).ok());
        match (&self.cost_device, stored) {
            (Some(d), _) => CostModel::for_device(d),
            (None, Some(models)) if !models.is_empty() => models[0].clone(),
            _ => CostModel::lavapipe(),
        }
    }

    /// The frame the cost model assumes for `volume`.
    pub fn frame_shape(&self, volume: &Volume) -> FrameShape {
        let d = volume.dims();
        let cells = [0, 1, 2].map(|a| d[a].saturating_sub(1) as u32);
        let mut f = FrameShape::new(cells, volume.spacing(), 1, FRAME_SIZE.0, FRAME_SIZE.1);
        f.slices = self.slices_hint.map_or(f.mean_width(), |s| s as f64);
        f
    }

    /// The library options for `volume`.
    pub fn options(&self, volume: &Volume) -> Result<BrickingOptions> {
        let texel_bytes = volume.voxel_type().texel_size() as u32;
        let efficiency = self.efficiency.unwrap_or(0.85);
        let min_extent = self.min_extent.unwrap_or(8);
        anyhow::ensure!(
            self.alpha_thres.is_finite() && (0.0..1.0).contains(&self.alpha_thres),
            "--alpha-thres {} must lie in [0, 1)",
            self.alpha_thres
        );
        anyhow::ensure!(
            efficiency.is_finite() && efficiency > 0.0 && efficiency <= 1.0,
            "--efficiency {efficiency} must lie in (0, 1]"
        );
        anyhow::ensure!(min_extent >= 1, "--min-extent must be at least 1");
        anyhow::ensure!(self.max_extent >= 2, "--max-extent must be at least 2");
        let o = BrickingOptions {
            method: self.method,
            alpha_thres: self.alpha_thres,
            amr: if self.seed_rule() {
                AmrOptions {
                    efficiency,
                    min_extent,
                    cost: None,
                }
            } else {
                let w = self.cost_model().weights(&self.frame_shape(volume));
                AmrOptions::cost_model(w, COST_MIN_EXTENT)
            },
            octree: OctreeOptions {
                leaf_size: self.leaf_size,
                merge_ratio: self.merge_ratio,
            },
            pack: PackOptions {
                max_extent: self.max_extent,
                budget_bytes: self.budget_mib.map(|m| m.saturating_mul(1 << 20)),
                pow2: self.pow2,
                texel_bytes,
                margin: self.ghost_margin,
            },
        };
        args::validate_bricking(&o, "bricking flags")?;
        Ok(o)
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
    let options = args.options(volume)?;
    let pb = spinner("building min/max pyramid");
    let (pyramid, pyramid_ms) = timed_pyramid(volume, args.pyramid_options(), repeat)?;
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

/// Bricks of a stack: a pyramid per channel, then the union of the channels'
/// relevance ([`sparsevol::core::channels::prepare`]); options from channel 0.
pub fn prepare_channels(
    loaded: &Loaded,
    stack: &super::channels::Stack,
    args: &BrickingArgs,
) -> Result<Prepared> {
    let volume = &loaded.volume;
    let mut options = args.options(volume)?;
    // The GPU atlas holds every channel's component in one texel.
    options.pack.texel_bytes = volume.voxel_type().texel_size() as u32
        * sparsevol::core::channels::atlas_components(stack.len()) as u32;
    let pb = spinner("building min/max pyramids");
    let mut volumes = vec![volume.clone()];
    volumes.extend(stack.more.iter().cloned());
    let mut pyramids = Vec::new();
    for v in &volumes {
        pyramids.push(timed_pyramid(v, args.pyramid_options(), 1)?.0);
    }
    pb.finish_and_clear();
    let pb = spinner("relevance of every channel, clustering, packing");
    let channels = sparsevol::core::channels::Channels::new(volumes)?;
    let prepared = sparsevol::core::channels::prepare(&channels, &pyramids, &stack.tfs, &options)?;
    pb.finish_and_clear();
    Ok(prepared)
}

/// Builds the pyramid `repeat` times (at least once); the pyramid and the median ms.
pub fn timed_pyramid(volume: &Volume, opts: PyramidOptions, repeat: u32) -> Result<(Pyramid, f64)> {
    // The memory gate for everything preparation allocates, before the pyramid.
    sparsevol::core::budget::preparation(volume.dims(), &opts)
        .check("preparing the pyramid, tags and atlas")?;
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

/// Orders and slices `prepared` for `cam` `repeat` times (at least once); the counts of
/// the geometry and the median ms of order + slicing. Each brick's triangles are made
/// and dropped ([`count_frame`]): the frame's geometry is never held, so statistics do
/// not add it to the peak memory.
pub fn timed_slicing(
    prepared: &Prepared,
    volume: &Volume,
    cam: &Camera,
    delta: f32,
    repeat: u32,
) -> (SliceCounts, f64) {
    let scene = FrameScene::new(volume, &prepared.tree, &prepared.layout);
    let mut times = Vec::new();
    let mut counts = SliceCounts::default();
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        counts = count_frame(&scene, cam, Slicing::Spacing(delta));
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    (counts, median(&mut times))
}

/// Median of a non-empty sample (sorted in place).
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() { 0.0 } else { v[v.len() / 2] }
}

/// Restarts [`peak_rss_mib`]'s peak from the present resident size (Linux:
/// `/proc/self/clear_refs`), so that the next reading is the peak of what ran in
/// between. Where the kernel does not allow it, the peak stays the process's.
pub fn reset_peak_rss() {
    std::fs::write("/proc/self/clear_refs", "5").ok();
}

/// Peak resident memory of this process so far, MiB (`VmHWM`; 0 where unknown).
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Refuses a slice count (given, or implied by a slice spacing in voxels) above the
/// volume's cap ([`sparsevol::core::budget::slice_cap`]) or whose geometry does not
/// fit in memory, before slicing: for commands that hold a frame's geometry.
pub fn check_slices(
    volume: &Volume,
    prepared: &Prepared,
    slices: u32,
    spacing_voxels: Option<f32>,
) -> Result<()> {
    use sparsevol::core::budget;
    let (n, delta) = check_slice_cap(volume, slices, spacing_voxels)?;
    let bricks = &prepared.tree.bricks;
    let polygons = budget::slice_polygon_bound(bricks, volume.spacing(), delta);
    budget::slice_geometry(polygons, bricks.len() as u64).check(&format!("slicing {n} slices"))?;
    Ok(())
}

/// Refuses a slice count above the volume's cap
/// ([`sparsevol::core::budget::slice_cap`]); the slices through the diagonal and the
/// slice distance in world units. Enough for commands that only count slices
/// ([`timed_slicing`] holds no geometry).
pub fn check_slice_cap(
    volume: &Volume,
    slices: u32,
    spacing_voxels: Option<f32>,
) -> Result<(u64, f64)> {
    use sparsevol::core::budget;
    let dims = volume.dims();
    let cap = budget::slice_cap(dims);
    let s = volume.spacing();
    let (lo, hi) = volume.world_bounds();
    let diag = (0..3)
        .map(|a| ((hi[a] - lo[a]) as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    // Slice distance in world units, and the slices through the diagonal: the most
    // that any view cuts.
    let delta = match spacing_voxels {
        Some(sp) => sp as f64 * s.iter().copied().fold(f32::INFINITY, f32::min) as f64,
        None => diag / slices.max(1) as f64,
    };
    let n = (diag / delta).ceil() as u64;
    anyhow::ensure!(
        n <= cap as u64,
        "{n} slices exceed the cap of {cap} for a {}x{}x{} volume ({} per voxel of its \
         diagonal): give fewer --slices or a larger --slice-spacing",
        dims[0],
        dims[1],
        dims[2],
        budget::SLICES_PER_VOXEL
    );
    Ok((n, delta))
}
