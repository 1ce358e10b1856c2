//! `sparsevol info`: what a data source holds (dims, type, spacing, range and the
//! `world_from_voxel` affine), as text or JSON.

use anyhow::Result;
use clap::Args;

use super::source::SourceArgs;
use sparsevol::core::world;

/// Flags of `sparsevol info`.
#[derive(Args, Debug, Clone)]
pub struct InfoArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    /// Print one JSON object (name, dims, type, spacing, range, world_from_voxel as
    /// 4 rows of 4) instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Loads the source and prints its description.
pub fn run(args: &InfoArgs) -> Result<()> {
    let l = args.source.load()?;
    let v = &l.volume;
    let m = v.world_from_voxel();
    if args.json {
        let (lo, hi) = v.range();
        let j = serde_json::json!({
            "name": l.name,
            "dims": v.dims(),
            "type": v.voxel_type(),
            "spacing": v.spacing(),
            "range": [lo, hi],
            "world_from_voxel": world::rows(&m),
            "space": v.anatomical_space().map(|s| s.code()),
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        println!(
            "{}: {:?} {} spacing {:?} range {:?}",
            l.name,
            v.dims(),
            v.voxel_type(),
            v.spacing(),
            v.range()
        );
        let space = v.anatomical_space().map_or("none".into(), |s| s.code());
        println!("world_from_voxel (anatomical space {space}):");
        for r in world::rows(&m) {
            println!("  {:>12} {:>12} {:>12} {:>12}", r[0], r[1], r[2], r[3]);
        }
    }
    Ok(())
}
