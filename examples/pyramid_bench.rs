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
    let pm = median(pyr_ms);
    println!(
        "{name} {:?}: pyramid {pm:.1} ms ({:.2} GB/s of samples), colormap change {:.2} ms (median of {repeat})",
        volume.dims(),
        bytes / (pm * 1e-3) / 1e9,
        median(prep_ms)
    );
    Ok(())
}
