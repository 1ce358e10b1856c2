//! Times a colormap change from scratch (relevance + clustering + packing, lavapipe's
//! cost model) on a built-in data set whose samples are converted to another type, to
//! compare the tagging paths across sample types and colormaps:
//! `cargo run --release --example colormap_change -- [NAME] [u8|u16|f32] [BANDS] [REPEAT]`.
//!
//! u16 samples are the u8 values times 257, f32 ones the values over 255 (the colormap's
//! domain follows), so every type draws the same structures. `BANDS` > 0 hides every
//! other run of that many colormap entries above the first visible one: many runs of
//! irrelevant codes, which take the label path instead of the bit path.

use std::time::Instant;

use sparsevol::core::amr::AmrOptions;
use sparsevol::core::bricking::{self, BrickingOptions};
use sparsevol::core::cost::{CostModel, FrameShape};
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::relevance::Relevance;
use sparsevol::core::volume::VoxelData;
use sparsevol::core::{TransferFunction, Volume, datasets};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("vessels", String::as_str);
    let kind = args.get(2).map_or("u8", String::as_str);
    let bands: usize = args.get(3).map_or(Ok(0), |s| s.parse())?;
    let repeat: usize = args.get(4).map_or(Ok(9), |s| s.parse())?;
    let volume = datasets::generate(name, 1.0, 1, &|_, _| {})?;
    let tf = datasets::default_colormap(name, &volume)?;
    let VoxelData::U8(samples) = volume.data() else {
        return Err(format!("{name} is not a u8 data set").into());
    };
    let (factor, data) = match kind {
        "u8" => (1.0, VoxelData::U8(samples.clone())),
        "u16" => (
            257.0,
            VoxelData::U16(samples.iter().map(|&v| v as u16 * 257).collect()),
        ),
        "f32" => (
            1.0 / 255.0,
            VoxelData::F32(samples.iter().map(|&v| v as f32 / 255.0).collect()),
        ),
        other => return Err(format!("sample type {other}: u8, u16 or f32").into()),
    };
    let volume = Volume::new(volume.dims(), volume.spacing(), data)?;
    let mut table = tf.table().to_vec();
    let first = table.iter().position(|e| e[3] > 0.0).unwrap_or(0);
    for (i, e) in table.iter_mut().enumerate().skip(first) {
        if ((i - first).checked_div(bands)).is_some_and(|run| run % 2 == 1) {
            e[3] = 0.0;
        }
    }
    let (lo, hi) = tf.domain();
    let tf = TransferFunction::from_table((lo * factor, hi * factor), table, tf.interpolation());

    let pyramid = Pyramid::build(&volume, PyramidOptions::default(), &|_, _| {})?;
    let cells = volume.dims().map(|n| n.saturating_sub(1) as u32);
    let shape = FrameShape::new(cells, volume.spacing(), 1200, 764, 793);
    let opts = BrickingOptions {
        amr: AmrOptions::cost_model(CostModel::lavapipe().weights(&shape), 4),
        ..Default::default()
    };
    let rel = Relevance::new(&tf, &pyramid, volume.spacing(), opts.alpha_thres);
    let runs = rel.gaps(usize::MAX).map_or(0, |g| g.len());
    let mut ms = Vec::new();
    let mut bricks = 0;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        let p = bricking::prepare(&volume, &pyramid, &tf, &opts)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        bricks = p.tree.bricks.len();
    }
    ms.sort_by(f64::total_cmp);
    println!(
        "{name} {kind}, {runs} runs of irrelevant codes: {bricks} bricks, colormap change {:.1} ms (median of {})",
        ms[ms.len() / 2],
        ms.len()
    );
    Ok(())
}
