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
    let loaded = args.source.load()?;
    let v = &loaded.volume;
    match ext.as_str() {
        "nrrd" => nrrd::write(&args.out, v, args.gzip)?,
        _ => metaimage::write(&args.out, v, args.gzip)?,
    }
    let [x, y, z] = v.dims();
    eprintln!(
        "wrote {}: {x}x{y}x{z} {} spacing {:?} world_from_voxel {}{}",
        args.out.display(),
        v.voxel_type(),
        v.spacing(),
        sparsevol::core::world::format_rows(&v.world_from_voxel()),
        if args.gzip { " (compressed)" } else { "" }
    );
    Ok(())
}
