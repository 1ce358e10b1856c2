//! Generation time and relevant-cell fraction (default colormap, α_thres = 0.03) of every
//! built-in data set.
//!
//! `cargo run --release --example datasets [-- SCALE [NAME...]]`: SCALE defaults to 1
//! (full size), NAMEs to all. With `DATASETS_PNG=DIR` in the environment, three
//! previews of each data set are written to DIR: `NAME.png`, the default colormap
//! composited along z (emission–absorption, one sample per voxel, black background);
//! `NAME_mip.png`, a grey maximum-intensity projection (log-scaled for float data); and
//! `NAME_mid.png`, the middle z-slice. `DATASETS_SEED=N` picks the seed (default 1).

use std::time::Instant;

use sparsevol::core::datasets::{self, NAMES};
use sparsevol::core::transfer::correct_alpha;
use sparsevol::core::{TransferFunction, Volume, VoxelData};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let scale: f32 = args.first().map_or(Ok(1.0), |s| s.parse())?;
    let png_dir = std::env::var("DATASETS_PNG").ok();
    let seed: u64 = std::env::var("DATASETS_SEED").map_or(Ok(1), |s| s.parse())?;
    let only: Vec<&str> = args.iter().skip(1).map(String::as_str).collect();
    println!(
        "{:<11} {:>15} {:>9} {:>10} {:>10}",
        "dataset", "dims", "gen (s)", "relevant", "rel. (s)"
    );
    for name in NAMES.iter().filter(|n| only.is_empty() || only.contains(n)) {
        let t = Instant::now();
        let v = datasets::generate(name, scale, seed, &|_, _| {})?;
        let gen_s = t.elapsed().as_secs_f64();
        let tf = datasets::default_colormap(name, &v)?;
        let t = Instant::now();
        let f = datasets::relevant_fraction(&v, &tf, 0.03);
        let rel_s = t.elapsed().as_secs_f64();
        let [x, y, z] = v.dims();
        println!(
            "{name:<11} {:>15} {gen_s:>9.2} {:>9.3}% {rel_s:>10.2}",
            format!("{x}x{y}x{z}"),
            100.0 * f
        );
        if let Some(dir) = &png_dir {
            composite(&v, &tf).save(format!("{dir}/{name}.png"))?;
            project(&v, false).save(format!("{dir}/{name}_mip.png"))?;
            project(&v, true).save(format!("{dir}/{name}_mid.png"))?;
        }
    }
    Ok(())
}

/// Maximum-intensity projection along z (or only the middle slice), as 8-bit grey.
fn project(v: &Volume, middle: bool) -> image::GrayImage {
    let [nx, ny, nz] = v.dims();
    let (lo, hi) = v.range();
    let float = matches!(v.data(), VoxelData::F32(_));
    let map = |x: f32| {
        let t = if float {
            ((x - lo).max(0.0) + 1e-3).ln() - 1e-3f32.ln()
        } else {
            x
        };
        let top = if float {
            (hi - lo + 1e-3).ln() - 1e-3f32.ln()
        } else {
            255.0
        };
        (255.0 * t / top).clamp(0.0, 255.0) as u8
    };
    image::GrayImage::from_fn(nx as u32, ny as u32, |i, j| {
        let ks = if middle { nz / 2..nz / 2 + 1 } else { 0..nz };
        let m = ks
            .map(|k| v.value(i as usize, j as usize, k))
            .fold(f32::NEG_INFINITY, f32::max);
        image::Luma([map(m)])
    })
}

/// Front-to-back compositing along −z under `tf`, one sample per voxel (= d0).
fn composite(v: &Volume, tf: &TransferFunction) -> image::RgbImage {
    let [nx, ny, nz] = v.dims();
    image::RgbImage::from_fn(nx as u32, ny as u32, |i, j| {
        let (mut c, mut a) = ([0f32; 3], 0f32);
        for k in (0..nz).rev() {
            let s = tf.lookup(v.value(i as usize, j as usize, k));
            let sa = correct_alpha(s[3], 1.0);
            for (ch, &x) in c.iter_mut().zip(&s[..3]) {
                *ch += (1.0 - a) * sa * x;
            }
            a += (1.0 - a) * sa;
            if a > 0.995 {
                break;
            }
        }
        image::Rgb(c.map(|x| (255.0 * x.clamp(0.0, 1.0)) as u8))
    })
}
