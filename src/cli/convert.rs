//! `sparsevol convert`: load any data source and write it as NRRD (`.nrrd`, raw or
//! gzip) or MetaImage (`.mha`, raw or zlib), or stream it into OME-Zarr (`.ome.zarr`:
//! OME-NGFF 0.5, 64³ zstd chunks, a 2× pyramid).

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;

use super::message::escape;
use super::source::SourceArgs;
use sparsevol::core::io::{metaimage, nrrd};

/// Flags of `sparsevol convert`.
#[derive(Args, Debug, Clone)]
pub struct ConvertArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    /// Output file: `.nrrd` (NRRD, data attached), `.mha` (MetaImage, data attached) or
    /// `.zarr` / `.ome.zarr` (OME-NGFF 0.5 directory; from an OME-Zarr input it is
    /// streamed chunk by chunk, re-chunked).
    #[arg(long)]
    pub out: PathBuf,
    /// Compress the samples (NRRD gzip encoding, MetaImage zlib).
    #[arg(long)]
    pub gzip: bool,
}

/// Loads the source and writes it.
pub fn run(args: &ConvertArgs) -> Result<()> {
    let ext = args
        .out
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if ext == "zarr" {
        return write_zarr(args);
    }
    if !matches!(ext.as_str(), "nrrd" | "mha") {
        bail!(
            "--out {}: unknown output format; expected a name ending in .nrrd or .mha (or \
             .ome.zarr for an OME-Zarr directory)",
            args.out.display()
        );
    }
    // Every channel of a multi-channel --input (written interleaved).
    let (loaded, more) = super::channels::load(&args.source, None)?;
    let count = 1 + more.len();
    let v = &loaded.volume;
    if more.is_empty() {
        match ext.as_str() {
            "nrrd" => nrrd::write(&args.out, v, args.gzip)?,
            _ => metaimage::write(&args.out, v, args.gzip)?,
        }
    } else {
        let mut all = vec![v.clone()];
        all.extend(more);
        let stack = sparsevol::core::channels::Channels::new(all)?;
        match ext.as_str() {
            "nrrd" => nrrd::write_channels(&args.out, &stack, args.gzip)?,
            _ => metaimage::write_channels(&args.out, &stack, args.gzip)?,
        }
    }
    let [x, y, z] = v.dims();
    eprintln!(
        "wrote {}: {x}x{y}x{z}{} {} spacing {:?} world_from_voxel {}{}",
        args.out.display(),
        if count > 1 {
            format!(" x {count} channels")
        } else {
            String::new()
        },
        v.voxel_type(),
        v.spacing(),
        sparsevol::core::world::format_rows(&v.world_from_voxel()),
        if args.gzip { " (compressed)" } else { "" }
    );
    Ok(())
}

/// Writes `--out X.ome.zarr`: an OME-Zarr input streams level by level from its chunks
/// (its `--level`, default the finest); any other source is loaded and cut into chunks.
fn write_zarr(args: &ConvertArgs) -> Result<()> {
    use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
    use sparsevol::core::chunked::VolumeChunks;
    use sparsevol::core::io::zarr;
    use std::io::IsTerminal;
    use std::sync::Arc;
    if args.gzip {
        bail!("--gzip: OME-Zarr output is always compressed with zstd; drop --gzip");
    }
    let bar = ProgressBar::new(0);
    if std::io::stderr().is_terminal() {
        bar.set_style(
            ProgressStyle::with_template("writing {msg} [{bar:40}] {pos}/{len} chunks {elapsed}")
                .expect("static template")
                .progress_chars("=> "),
        );
        bar.set_message(args.out.display().to_string());
    } else {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    let report = bar.clone();
    let opts = zarr::WriteOptions {
        progress: Some(Arc::new(move |done, total| {
            report.set_length(total);
            report.set_position(done);
        })),
        name: args
            .out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned()),
        ..Default::default()
    };
    let input = args.source.input.as_deref().filter(|p| zarr::is_zarr(p));
    let written = if let Some(path) = input {
        // Streaming needs no whole-volume memory: `auto` means the finest level here.
        let src = args.source.open_zarr_lazily(path)?;
        zarr::write_ome_zarr(&src, &args.out, &opts)?
    } else if args.source.dataset.as_deref() == Some(sparsevol::core::sparsegen::NAME) {
        // The chunk-wise generator streams: nothing ever holds the whole array.
        let src =
            sparsevol::core::sparsegen::SparseTubes::new(args.source.scale, args.source.seed)?;
        zarr::write_ome_zarr(&src, &args.out, &opts)?
    } else {
        let loaded = args.source.load()?;
        let src = VolumeChunks::new(&loaded.volume, [opts.chunk; 3], loaded.name.clone());
        zarr::write_ome_zarr(&src, &args.out, &opts)?
    };
    bar.finish_and_clear();
    for n in &written.notes {
        eprintln!(
            "note: {}: {}",
            escape(&args.out.display().to_string()),
            escape(n)
        );
    }
    let levels: Vec<String> = written
        .levels
        .iter()
        .map(|d| format!("{}x{}x{}", d[0], d[1], d[2]))
        .collect();
    eprintln!(
        "wrote {}: OME-NGFF 0.5, levels {}, {} of {} chunks stored (the rest all zero)",
        args.out.display(),
        levels.join(" "),
        written.chunks_stored,
        written.chunks_total
    );
    Ok(())
}
