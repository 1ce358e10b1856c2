//! Times the min/max pyramid and the colormap-change path on a built-in data set:
//! `cargo run --release --example pyramid_bench -- [NAME] [SCALE] [REPEAT]`.

use std::time::Instant;

use sparsevol::core::bricking::{self, BrickingOptions};
use sparsevol::core::datasets;
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("neurons", String::as_str);
    let scale: f32 = args.get(2).map_or(Ok(1.0), |s| s.parse())?;
    let repeat: usize = args.get(3).map_or(Ok(5), |s| s.parse())?;
    let volume = datasets::generate(name, scale, 1, &|_, _| {})?;
    let tf = datasets::default_colormap(name, &volume)?;
    // A plain memory pass over the same bytes for scale: the sum of all samples.
    let bytes = volume.bytes() as f64;
    let mut pyr_ms = Vec::new();
    let mut pyramid = None;
    for _ in 0..repeat {
        let t = Instant::now();
        pyramid = Some(Pyramid::build(
            &volume,
            PyramidOptions::default(),
            &|_, _| {},
        )?);
        pyr_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let pyramid = pyramid.ok_or("no pyramid")?;
    let opts = BrickingOptions::default();
    let mut prep_ms = Vec::new();
    for _ in 0..repeat {
        let t = Instant::now();
        let p = bricking::prepare(&volume, &pyramid, &tf, &opts)?;
        prep_ms.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(p);
    }
    // The first build of this process is cold: its output pages are touched for the
    // first time (the samples were, when the volume was generated).
    let cold = pyr_ms[0];
    let pm = median(pyr_ms);
    // Memory-bandwidth yardsticks on this machine: a parallel read of the samples, and a
    // parallel write of as many bytes as the finest level holds.
    use rayon::prelude::*;
    let (mut read_ms, mut write_ms) = (Vec::new(), Vec::new());
    let level_bytes = (pyramid.bytes() as usize).max(1);
    let mut sink = vec![0u8; level_bytes];
    for _ in 0..repeat {
        let t = Instant::now();
        let sum: u64 = match volume.data() {
            sparsevol::core::VoxelData::U8(v) => v
                .par_chunks(1 << 16)
                .map(|c| c.iter().map(|&x| x as u64).sum::<u64>())
                .sum(),
            _ => 0,
        };
        std::hint::black_box(sum);
        read_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        sink.par_chunks_mut(1 << 16).for_each(|c| c.fill(7));
        std::hint::black_box(&sink);
        write_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let (rm, wm) = (median(read_ms), median(write_ms));
    println!(
        "yardsticks: parallel read of the samples {rm:.1} ms ({:.2} GB/s); parallel write of {} MB (the pyramid's size) {wm:.1} ms ({:.2} GB/s)",
        bytes / (rm * 1e-3) / 1e9,
        level_bytes / 1_000_000,
        level_bytes as f64 / (wm * 1e-3) / 1e9
    );
    println!(
        "{name} {:?}: pyramid cold {cold:.1} ms ({:.2} GB/s), warm {pm:.1} ms ({:.2} GB/s of samples), {} bytes; colormap change {:.2} ms (median of {repeat})",
        volume.dims(),
        bytes / (cold * 1e-3) / 1e9,
        bytes / (pm * 1e-3) / 1e9,
        pyramid.bytes(),
        median(prep_ms)
    );
    Ok(())
}
