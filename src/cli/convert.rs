//! `sparsevol convert`: load any data source and write it as NRRD (`.nrrd`, raw or
//! gzip) or MetaImage (`.mha`, raw or zlib).

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;

use super::source::SourceArgs;
use sparsevol::core::io::{metaimage, nrrd};

/// Flags of `sparsevol convert`.
#[derive(Args, Debug, Clone)]
pub struct ConvertArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    /// Output file: `.nrrd` (NRRD, data attached) or `.mha` (MetaImage, data attached).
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
    if !matches!(ext.as_str(), "nrrd" | "mha") {
        bail!(
            "--out {}: unknown output format; expected a name ending in .nrrd or .mha",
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
