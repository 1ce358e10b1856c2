//! The lazy path of `stats` and `render` for chunked inputs: open the chunk index
//! (built in one pass with a progress bar, or read from its sidecar), then read only the
//! chunks the colormap needs ([`sparsevol::core::lazy`]).

use std::io::IsTerminal;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde_json::json;

use sparsevol::core::TransferFunction;
use sparsevol::core::chunked::ChunkSource;
use sparsevol::core::chunkindex::{ChunkIndex, IndexOrigin};
use sparsevol::core::lazy::LazyVolume;
use sparsevol::core::resident::Resident;
use sparsevol::core::{Volume, budget};
#[cfg(feature = "viewer")]
use sparsevol::viewer::rebrick::ChunkedInput;

use super::message::escape;
use super::prepare::{BrickingArgs, Scene, spinner};
use super::source::Loaded;

/// A chunked source with its index open.
pub struct Chunked {
    pub source: Box<dyn ChunkSource>,
    pub index: Arc<ChunkIndex>,
    pub name: String,
    /// The built-in data set it is, if any (picks the default colormap).
    pub dataset: Option<String>,
    index_ms: f64,
    cached: bool,
    budget: u64,
}

/// What the lazy path reports: chunks read of the total, index and load costs.
pub struct Report(pub serde_json::Value);

impl Chunked {
    /// Opens the index of `source` (sidecar or one pass); `budget` caps the decoded
    /// chunks held (default: half of the memory available).
    pub fn open(
        source: Box<dyn ChunkSource>,
        name: String,
        dataset: Option<String>,
        budget_mib: Option<u64>,
    ) -> Result<Self> {
        let dims = source.dims();
        let bar = ProgressBar::new(0);
        if std::io::stderr().is_terminal() {
            bar.set_style(
                ProgressStyle::with_template("indexing chunks [{bar:40}] {pos}/{len} {elapsed}")
                    .expect("static template")
                    .progress_chars("=> "),
            );
        } else {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        let t = Instant::now();
        let (index, origin) = ChunkIndex::open(&*source, &|done, total| {
            bar.set_length(total);
            bar.set_position(done);
        })
        .with_context(|| format!("indexing {}", source.describe()))?;
        bar.finish_and_clear();
        let index_ms = t.elapsed().as_secs_f64() * 1e3;
        if let IndexOrigin::Built { cached: Some(w) } = &origin {
            if let Some(why) = &w.replaced {
                eprintln!(
                    "note: chunk index sidecar {} was {}; rebuilt",
                    w.path.display(),
                    escape(why)
                );
            }
            if let Some(e) = &w.error {
                eprintln!("note: chunk index not cached: {}", escape(e));
            }
        }
        let budget = match budget_mib {
            Some(m) => m.saturating_mul(1 << 20),
            None => budget::available().bytes / 2,
        };
        let _ = dims;
        Ok(Chunked {
            source,
            index: Arc::new(index),
            name,
            dataset,
            index_ms,
            cached: origin == IndexOrigin::Cached,
            budget,
        })
    }

    /// The volume before any chunk is read (dims, type, range, affine): what the
    /// colormap and the bricking flags are resolved against.
    pub fn empty_loaded(&self) -> Result<Loaded> {
        let resident = Resident::new(self.index.clone(), vec![None; self.index.len()])?;
        Ok(Loaded {
            name: self.name.clone(),
            volume: Volume::from_resident(Arc::new(resident), self.source.world_from_voxel())?,
            dataset: self.dataset.clone(),
        })
    }

    /// Bricks for `tf`, reading only the chunks it needs: the scene, the loaded
    /// (chunk-backed) volume and the report.
    pub fn prepare(
        &self,
        tf: TransferFunction,
        args: &BrickingArgs,
    ) -> Result<(Scene, Loaded, Report)> {
        let empty = self.empty_loaded()?;
        let options = args.options(&empty.volume)?;
        let popts = args.pyramid_options();
        self.check_pyramid(&popts)?;
        let mut lazy = LazyVolume::new(&*self.source, self.index.clone(), self.budget)?;
        let pb = spinner("reading relevant chunks, pyramid, bricks");
        let t = Instant::now();
        let got = lazy.prepare(&tf, &options, popts)?;
        let prepare_ms = t.elapsed().as_secs_f64() * 1e3;
        pb.finish_and_clear();
        let res = got.volume.resident().map_or(0, |r| r.resident_count());
        let c = lazy.counters();
        // The loader keeps its pyramid for the next colormap; there is none here.
        drop(lazy);
        let total = self.index.len();
        let report = json!({
            "chunk_shape": self.index.chunk,
            "chunks_total": total,
            "chunks_relevant": got.relevant_chunks,
            "chunks_needed": got.needed_chunks,
            "chunks_read": c.chunks_read,
            "chunks_resident": res,
            "chunks_faces_only": got.faces_chunks,
            "bytes_read": c.bytes_read,
            "resident_bytes": got.volume.bytes(),
            "volume_bytes": self.index.dims.iter().map(|&n| n as u64).product::<u64>()
                * self.index.voxel_type.size() as u64,
            "index_ms": self.index_ms,
            "index_cached": self.cached,
            "lazy_prepare_ms": prepare_ms,
            "load_ms": got.load_ms,
            "budget_bytes": self.budget,
        });
        let scene = Scene {
            pyramid: Arc::unwrap_or_clone(got.pyramid),
            pyramid_ms: got.pyramid_ms,
            tf,
            options,
            prepared: got.prepared,
        };
        let loaded = Loaded {
            name: self.name.clone(),
            volume: got.volume,
            dataset: self.dataset.clone(),
        };
        Ok((scene, loaded, Report(report)))
    }
}

/// The chunked source the flags name with its empty stand-in (see
/// [`Chunked::empty_loaded`]), or the volume they name loaded whole for an upload: what
/// the commands that draw start from.
pub fn open_for_upload(
    source: &super::source::SourceArgs,
    bricking: &BrickingArgs,
) -> Result<(Option<Chunked>, Loaded)> {
    let chunked = source.chunked()?;
    let loaded = match &chunked {
        Some(c) => c.empty_loaded()?,
        None => source.load_for_upload(bricking)?,
    };
    Ok((chunked, loaded))
}

/// Bricks for `tf`: through the lazy path for a chunked source (which then returns
/// the chunk-backed volume and its report), else on `loaded` in memory.
pub fn prepare_either(
    chunked: Option<&Chunked>,
    loaded: Loaded,
    tf: TransferFunction,
    args: &BrickingArgs,
) -> Result<(Scene, Loaded, Option<Report>)> {
    match chunked {
        Some(c) => {
            let (scene, loaded, report) = c.prepare(tf, args)?;
            Ok((scene, loaded, Some(report)))
        }
        None => Ok((super::prepare::prepare(&loaded, tf, args, 1)?, loaded, None)),
    }
}

impl Chunked {
    /// The memory gate: the pyramid's stored levels plus the chunk budget's worth of
    /// samples at most (the loader refuses a colormap needing more).
    fn check_pyramid(&self, popts: &sparsevol::core::pyramid::PyramidOptions) -> Result<()> {
        let pyramid_bytes =
            sparsevol::core::pyramid::Pyramid::estimated_bytes(self.index.dims, popts);
        budget::Estimate::default()
            .with("pyramid", pyramid_bytes)
            .check("preparing the pyramid of a chunked volume")?;
        Ok(())
    }

    /// The source for the viewer's re-bricking worker, which reads chunks as
    /// colormaps need them (after the same memory gate as [`Chunked::prepare`]).
    #[cfg(feature = "viewer")]
    pub fn into_viewer_input(self, args: &BrickingArgs) -> Result<ChunkedInput> {
        let pyramid = args.pyramid_options();
        self.check_pyramid(&pyramid)?;
        Ok(ChunkedInput {
            source: self.source,
            index: self.index,
            budget: self.budget,
            pyramid,
        })
    }
}

impl Report {
    /// One line for the text output.
    pub fn line(&self) -> String {
        let r = &self.0;
        format!(
            "chunks read {} of {} ({} relevant), {:.1} MiB resident of {:.1} MiB; index {:.1} ms ({})",
            r["chunks_read"],
            r["chunks_total"],
            r["chunks_relevant"],
            r["resident_bytes"].as_f64().unwrap_or(0.0) / (1 << 20) as f64,
            r["volume_bytes"].as_f64().unwrap_or(0.0) / (1 << 20) as f64,
            r["index_ms"].as_f64().unwrap_or(0.0),
            if r["index_cached"].as_bool() == Some(true) {
                "cached"
            } else {
                "built"
            }
        )
    }
}
