//! Where a command's volume comes from: a built-in data set, a raw file, or (later) a
//! file with a header.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use super::args;
use super::message::escape;
use sparsevol::core::io::colormap::{OpacityRamp, load_colormap};
use sparsevol::core::io::raw::{RawDesc, parse_triple, read_raw};
use sparsevol::core::io::zarr;
use sparsevol::core::volume::VoxelType;
use sparsevol::core::{ControlPoint, TransferFunction, Volume, datasets};

/// The data-source flags every command shares.
#[derive(Args, Debug, Clone)]
pub struct SourceArgs {
    /// Built-in data set: neurons, vessels, molecule, brain, peak, blackholes; or
    /// sparse-tubes, generated chunk by chunk at 512·scale samples per axis (scale up
    /// to 8) and read lazily by `stats` and `render`.
    #[arg(long, conflicts_with = "raw")]
    pub dataset: Option<String>,
    /// Volume file with a header: NRRD (.nrrd, .nhdr), NIfTI (.nii, .nii.gz), MetaImage
    /// (.mha, .mhd) or a TIFF stack (.tif); or an OME-Zarr / Zarr directory (.zarr,
    /// .ome.zarr) or http:// URL; dims, spacing and type come from the file.
    #[arg(long, conflicts_with_all = ["raw", "dataset"])]
    pub input: Option<PathBuf>,
    /// Resolution level of an OME-Zarr --input: N (0 is the finest) or `auto` (the
    /// finest level whose load fits the memory available). Default: auto.
    #[arg(long, value_name = "N|auto", value_parser = parse_level)]
    pub level: Option<zarr::Level>,
    /// Shrink the built-in data set by this factor per axis.
    #[arg(long, default_value_t = 1.0, value_parser = args::scale, value_name = args::SCALE.text)]
    pub scale: f32,
    /// Seed of the built-in generator.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Headerless file: samples x fastest, little endian (needs --dims and --type);
    /// a name ending in .gz is read through gzip.
    #[arg(long)]
    pub raw: Option<PathBuf>,
    /// Samples per axis of --raw: X,Y,Z.
    #[arg(long, requires = "raw")]
    pub dims: Option<String>,
    /// Sample type of --raw: u8, u16 or f32.
    #[arg(long = "type", requires = "raw")]
    pub voxel_type: Option<String>,
    /// Physical spacing of --raw: SX,SY,SZ.
    #[arg(long, requires = "raw")]
    pub spacing: Option<String>,
    /// Chunked inputs (`--dataset sparse-tubes`): most MiB of decoded chunks held
    /// (default: half of the memory available).
    #[arg(long, value_name = "MIB")]
    pub chunk_budget_mib: Option<u64>,
}

/// A loaded volume and the name it goes by in reports.
pub struct Loaded {
    pub name: String,
    pub volume: Volume,
    /// The built-in data set it was generated from, if any (picks the default colormap).
    pub dataset: Option<String>,
}

impl SourceArgs {
    /// Loads the volume for a command that then builds the pyramid and bricks with
    /// `bricking`: the memory gate of every reader counts that preparation too, so a
    /// volume whose preparation cannot fit is refused before its samples are read.
    pub fn load_for_bricking(&self, bricking: &super::prepare::BrickingArgs) -> Result<Loaded> {
        let pyr = bricking.pyramid_options();
        sparsevol::core::budget::with_plan(
            move |dims| sparsevol::core::budget::preparation(dims, &pyr),
            || self.load(),
        )
    }

    /// [`SourceArgs::load_for_bricking`] for a command that uploads an atlas: the gate
    /// also counts the host side of the upload (the staging ring).
    pub fn load_for_upload(&self, bricking: &super::prepare::BrickingArgs) -> Result<Loaded> {
        use sparsevol::core::budget;
        use sparsevol::gpu::stream::StreamDesc;
        let pyr = bricking.pyramid_options();
        let ring = StreamDesc::default();
        budget::with_plan(
            move |dims| {
                budget::preparation(dims, &pyr)
                    .and(budget::atlas_staging(ring.chunk_bytes, ring.chunk_count))
            },
            || self.load(),
        )
    }

    /// The OME-Zarr image at `path` for reading chunk by chunk, with its notes printed:
    /// `--level auto` means the finest level here (nothing holds the whole level, so
    /// there is no memory reason to pick a coarser one).
    pub fn open_zarr_lazily(&self, path: &std::path::Path) -> Result<zarr::ZarrSource> {
        let level = match self.level.unwrap_or_default() {
            zarr::Level::Auto => zarr::Level::Index(0),
            l => l,
        };
        let src = zarr::open(&path.to_string_lossy(), level)?;
        for n in src.notes() {
            eprintln!(
                "note: {}: {}",
                escape(&path.display().to_string()),
                escape(n)
            );
        }
        Ok(src)
    }

    /// The chunked source these flags name, with its index open, for the lazy path
    /// (only the chunks a colormap needs are read); `None` for in-memory sources.
    pub fn chunked(&self) -> Result<Option<super::lazy::Chunked>> {
        use sparsevol::core::sparsegen::{self, SparseTubes};
        if self.dataset.as_deref() == Some(sparsegen::NAME) {
            let src = SparseTubes::new(self.scale, self.seed)?;
            let name = format!("{} (scale {})", sparsegen::NAME, self.scale);
            return Ok(Some(super::lazy::Chunked::open(
                Box::new(src),
                name,
                Some(sparsegen::NAME.to_string()),
                self.chunk_budget_mib,
            )?));
        }
        // An OME-Zarr input reads only the chunks the colormap needs; `--level auto` is
        // the finest level here (the memory gate counts resident chunks, not the level).
        if let Some(path) = self.input.as_deref().filter(|p| zarr::is_zarr(p)) {
            let src = self.open_zarr_lazily(path)?;
            let name = sparsevol::core::chunked::ChunkSource::describe(&src);
            return Ok(Some(super::lazy::Chunked::open(
                Box::new(src),
                name,
                None,
                self.chunk_budget_mib,
            )?));
        }
        Ok(None)
    }

    /// Loads or generates the volume.
    pub fn load(&self) -> Result<Loaded> {
        // clap's `requires = "raw"` is not enforced for flattened groups: check here
        // that --dims, --type and --spacing are not silently ignored.
        if self.raw.is_none() {
            for (flag, given) in [
                ("--dims", self.dims.is_some()),
                ("--type", self.voxel_type.is_some()),
                ("--spacing", self.spacing.is_some()),
            ] {
                if given {
                    bail!(
                        "{flag} describes a headerless --raw file; with --input or --dataset \
                         dims, type and spacing come from the source, so {flag} would be ignored"
                    );
                }
            }
        }
        let is_zarr = self.input.as_deref().is_some_and(zarr::is_zarr);
        if self.level.is_some() && !is_zarr {
            bail!(
                "--level picks a resolution of an OME-Zarr --input (a .zarr directory or URL); \
                 this source has one resolution"
            );
        }
        if let Some(path) = &self.input {
            let (volume, notes) = if is_zarr {
                read_zarr_with_progress(path, self.level.unwrap_or_default())?
            } else {
                sparsevol::core::io::read_volume(path)?
            };
            for n in notes {
                eprintln!(
                    "note: {}: {}",
                    escape(&path.display().to_string()),
                    escape(&n)
                );
            }
            let name = file_label(path);
            return Ok(Loaded {
                name,
                volume,
                dataset: None,
            });
        }
        if let Some(path) = &self.raw {
            let dims = self.dims.as_deref().context("--raw needs --dims X,Y,Z")?;
            let ty = self
                .voxel_type
                .as_deref()
                .context("--raw needs --type u8|u16|f32")?;
            let desc = RawDesc {
                dims: parse_triple(dims, "--dims")?,
                voxel_type: VoxelType::parse(ty)?,
                spacing: match &self.spacing {
                    Some(s) => parse_triple(s, "--spacing")?,
                    None => [1.0; 3],
                },
            };
            let volume = read_raw(path, desc)?;
            let name = file_label(path);
            return Ok(Loaded {
                name,
                volume,
                dataset: None,
            });
        }
        let Some(name) = &self.dataset else {
            bail!(
                "no data source: give --dataset NAME, --input FILE or --raw FILE --dims X,Y,Z --type T"
            );
        };
        if name == sparsevol::core::sparsegen::NAME {
            // Chunk-wise generator, assembled whole for the in-memory commands.
            let src = sparsevol::core::sparsegen::SparseTubes::new(self.scale, self.seed)?;
            return Ok(Loaded {
                name: name.clone(),
                volume: sparsevol::core::lazy::read_whole(&src)?,
                dataset: Some(name.clone()),
            });
        }
        let volume = generate_with_progress(name, self.scale, self.seed)?;
        Ok(Loaded {
            name: name.clone(),
            volume,
            dataset: Some(name.clone()),
        })
    }
}

/// `--level`: N or auto.
fn parse_level(s: &str) -> std::result::Result<zarr::Level, String> {
    zarr::Level::parse(s).map_err(|e| e.to_string())
}

/// Reads an OME-Zarr level with a progress bar over its chunks on a terminal (none
/// when stderr is piped).
fn read_zarr_with_progress(
    path: &std::path::Path,
    level: zarr::Level,
) -> Result<sparsevol::core::io::Loaded> {
    use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
    use std::io::IsTerminal;
    let src = zarr::open(&path.to_string_lossy(), level)?;
    let bar = ProgressBar::new(0);
    if std::io::stderr().is_terminal() {
        bar.set_style(
            ProgressStyle::with_template("reading {msg} [{bar:40}] {pos}/{len} chunks {elapsed}")
                .expect("static template")
                .progress_chars("=> "),
        );
        bar.set_message(file_label(path));
    } else {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    let loaded = src.read_volume(&|done, total| {
        bar.set_length(total);
        bar.set_position(done);
    })?;
    bar.finish_and_clear();
    Ok(loaded)
}

/// A file's name for reports (the whole path when it has none).
fn file_label(path: &std::path::Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into(),
    )
}

/// Generates a built-in data set, with a progress bar on a terminal and none when
/// stderr is piped.
fn generate_with_progress(name: &str, scale: f32, seed: u64) -> Result<Volume> {
    use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
    use std::io::IsTerminal;
    let bar = ProgressBar::new(0);
    if std::io::stderr().is_terminal() {
        bar.set_style(
            ProgressStyle::with_template("generating {msg} [{bar:40}] {percent}% {elapsed}")
                .expect("static template")
                .progress_chars("=> "),
        );
        bar.set_message(name.to_string());
    } else {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    let volume = datasets::generate(name, scale, seed, &|done, total| {
        bar.set_length(total);
        bar.set_position(done);
    })
    .with_context(|| format!("generating data set `{name}`"))?;
    bar.finish_and_clear();
    Ok(volume)
}

/// The colormap flag every rendering command shares.
#[derive(Args, Debug, Clone)]
pub struct TfArgs {
    /// Colormap: a CSV file of `value,r,g,b,a` control points (value in data units,
    /// alpha per voxel spacing), a ParaView colormap .json, an MRIcron/ImageJ .lut, or a
    /// preset (viridis, magma, inferno, plasma, cividis, turbo, grays, ...) stretched over
    /// the data range. Default: the data set's own colormap, else a ramp.
    #[arg(long)]
    pub tf: Option<String>,
    /// Opacity ramp in data units for presets, LUTs and ParaView maps: `lo:hi[:max]`
    /// (0 below lo, rising linearly to max, default 1, at hi).
    #[arg(long)]
    pub opacity: Option<String>,
}

impl TfArgs {
    /// The transfer function for `loaded`.
    pub fn resolve(&self, loaded: &Loaded) -> Result<TransferFunction> {
        let entries = match loaded.volume.voxel_type() {
            VoxelType::U8 => 256,
            _ => sparsevol::core::transfer::DEFAULT_ENTRIES,
        };
        let opacity = self
            .opacity
            .as_deref()
            .map(OpacityRamp::parse)
            .transpose()?;
        if let Some(spec) = self.tf.as_deref().or(opacity.map(|_| "grays")) {
            let (tf, notes) = load_colormap(spec, loaded.volume.range(), entries, opacity)?;
            for n in notes {
                eprintln!("note: colormap {}: {}", escape(spec), escape(&n));
            }
            return Ok(tf);
        }
        if let Some(name) = &loaded.dataset {
            return Ok(datasets::default_colormap(name, &loaded.volume)?);
        }
        Ok(default_ramp(&loaded.volume, entries)?)
    }
}

/// A grey ramp that hides the lowest quarter of the range.
fn default_ramp(volume: &Volume, entries: usize) -> sparsevol::core::Result<TransferFunction> {
    let (lo, hi) = volume.range();
    let q = lo + 0.25 * (hi - lo);
    let points = [
        ControlPoint {
            value: lo,
            rgba: [0.0, 0.0, 0.0, 0.0],
        },
        ControlPoint {
            value: q,
            rgba: [0.2, 0.2, 0.2, 0.0],
        },
        ControlPoint {
            value: hi,
            rgba: [1.0, 1.0, 1.0, 0.6],
        },
    ];
    TransferFunction::from_points(&points, entries)
}
