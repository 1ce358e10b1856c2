//! `sparsevol bench-upload`: the staging knobs swept for people tuning texture upload
//! bandwidth — chunk size × chunk count × serial/parallel gather, for full and AMR
//! bricks of one data set — as a table, JSON and SVG bar charts. Every row is the
//! median (by wall time) of `--repeat` fresh uploads.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context as _, Result, bail};
use clap::Args;
use serde_json::json;

use sparsevol::core::bricking::Method;
use sparsevol::gpu::{Context, ContextDesc, Offscreen, OffscreenDesc, StreamDesc, Validation};

use super::plot::{Bar, bar_chart};
use super::prepare::{BrickingArgs, median, prepare, spinner};
use super::source::{SourceArgs, TfArgs};

#[derive(Args, Debug)]
pub struct BenchUploadArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    #[command(flatten)]
    pub tf: TfArgs,
    /// Comma-separated staging chunk sizes in MiB (fractions allowed, ≥ 1/16).
    #[arg(long, default_value = "1,4,16")]
    pub chunk_mib: String,
    /// Comma-separated staging chunk counts (ring lengths).
    #[arg(long, default_value = "1,2,3")]
    pub chunks: String,
    /// Comma-separated gather modes: serial, parallel.
    #[arg(long, default_value = "serial,parallel")]
    pub gather: String,
    /// Comma-separated bricking strategies (full, amr, octree).
    #[arg(long, default_value = "full,amr")]
    pub methods: String,
    /// Fresh uploads per configuration; the median by wall time is reported.
    #[arg(long, default_value_t = 3)]
    pub repeat: u32,
    /// Vulkan device: a substring of its name.
    #[arg(long)]
    pub device: Option<String>,
    /// Write the rows as JSON to this file.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
    /// Write SVG bar charts (wall and device MB/s) into this folder.
    #[arg(long)]
    pub plots: Option<std::path::PathBuf>,
}

fn list<T: std::str::FromStr>(s: &str, flag: &str) -> Result<Vec<T>> {
    s.split(',')
        .map(|p| {
            p.trim()
                .parse::<T>()
                .map_err(|_| anyhow::anyhow!("--{flag} `{s}`: `{p}` is not valid"))
        })
        .collect()
}

pub fn run(args: BenchUploadArgs) -> Result<()> {
    let sizes: Vec<f64> = list(&args.chunk_mib, "chunk-mib")?;
    if let Some(s) = sizes.iter().find(|s| !(s.is_finite() && **s >= 1.0 / 16.0)) {
        bail!("--chunk-mib {s}: chunks must be at least 1/16 MiB");
    }
    let counts: Vec<u32> = list(&args.chunks, "chunks")?;
    if counts.contains(&0) {
        bail!("--chunks: a ring needs at least one chunk");
    }
    let gathers: Vec<bool> = args
        .gather
        .split(',')
        .map(|g| match g.trim() {
            "serial" => Ok(false),
            "parallel" => Ok(true),
            other => bail!("--gather `{other}`: expected serial or parallel"),
        })
        .collect::<Result<_>>()?;
    let methods: Vec<Method> = list(&args.methods, "methods")?;
    anyhow::ensure!(args.repeat > 0, "--repeat must be at least 1");

    let ctx = Context::new(&ContextDesc {
        app_name: "sparsevol bench-upload".into(),
        device_filter: args.device.clone(),
        validation: Validation::Off,
    })
    .context("creating the Vulkan device")?;
    let rows = sweep(&ctx, &args, &sizes, &counts, &gathers, &methods);
    // SAFETY: `sweep` destroyed every offscreen host it made.
    unsafe { ctx.destroy() };
    let rows = rows?;

    println!(
        "| method | chunk MiB | chunks | gather | bytes | regions | submissions | staging MiB | wall ms | wall MB/s | device MB/s | gather ms | gather MB/s | memcpy MB/s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.0} | {:.0} | {:.1} | {:.0} | {:.0} |",
            r["method"].as_str().unwrap_or(""),
            r["chunk_mib"],
            r["chunks"],
            r["gather"].as_str().unwrap_or(""),
            r["bytes"],
            r["regions"],
            r["submissions"],
            r["staging_bytes"].as_f64().unwrap_or(0.0) / (1 << 20) as f64,
            r["wall_ms"].as_f64().unwrap_or(0.0),
            r["wall_mb_per_s"].as_f64().unwrap_or(0.0),
            r["device_mb_per_s"].as_f64().unwrap_or(0.0),
            r["gather_ms"].as_f64().unwrap_or(0.0),
            r["gather_mb_per_s"].as_f64().unwrap_or(0.0),
            r["host_memcpy_mb_per_s"].as_f64().unwrap_or(0.0),
        );
    }
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&rows)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(dir) = &args.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for (key, file, title) in [
            (
                "wall_mb_per_s",
                "upload-wall.svg",
                "Upload throughput (wall)",
            ),
            (
                "device_mb_per_s",
                "upload-device.svg",
                "Upload throughput (device timestamps)",
            ),
        ] {
            let bars: Vec<Bar> = rows
                .iter()
                .map(|r| Bar {
                    group: format!("{} MiB × {}", r["chunk_mib"], r["chunks"]),
                    series: format!(
                        "{} {}",
                        r["method"].as_str().unwrap_or(""),
                        r["gather"].as_str().unwrap_or("")
                    ),
                    value: r[key].as_f64().unwrap_or(0.0),
                })
                .collect();
            let path = dir.join(file);
            std::fs::write(&path, bar_chart(title, "MB/s", &bars))
                .with_context(|| format!("writing {}", path.display()))?;
        }
    }
    Ok(())
}

fn sweep(
    ctx: &Context,
    args: &BenchUploadArgs,
    sizes: &[f64],
    counts: &[u32],
    gathers: &[bool],
    methods: &[Method],
) -> Result<Vec<serde_json::Value>> {
    let loaded = args.source.load()?;
    let tf = args.tf.resolve(&loaded)?;
    let volume = Arc::new(loaded.volume.clone());
    let mut rows = Vec::new();
    for &method in methods {
        let bricking = BrickingArgs {
            method,
            ..default_bricking()
        };
        let mut b = bricking.clone();
        b.max_extent = b
            .max_extent
            .min(ctx.properties().limits.max_image_dimension3_d);
        let scene = prepare(&loaded, tf.clone(), &b, 1)?;
        let p = &scene.prepared;
        let memcpy = host_memcpy_mb_per_s(p.layout.bytes() as usize);
        let pb = spinner(&format!("{method}: sweeping staging knobs"));
        for &mib in sizes {
            for &count in counts {
                for &parallel in gathers {
                    let stream = StreamDesc {
                        chunk_bytes: (mib * (1 << 20) as f64) as u64,
                        chunk_count: count,
                        parallel_gather: parallel,
                    };
                    let mut runs = Vec::new();
                    for _ in 0..args.repeat {
                        let mut desc = OffscreenDesc::new(8, 8);
                        desc.stream = stream;
                        let mut off = Offscreen::with_desc(ctx, &desc)?;
                        let r = off.load(ctx, volume.clone(), &scene.tf, &p.tree.bricks, &p.layout);
                        off.destroy(ctx);
                        let u = r?.1;
                        runs.push((u, u.staging_peak_bytes));
                    }
                    runs.sort_by(|a, b| a.0.wall_ms.total_cmp(&b.0.wall_ms));
                    let (u, staging) = runs[runs.len() / 2];
                    rows.push(json!({
                        "dataset": loaded.name,
                        "method": method.to_string(),
                        "chunk_mib": mib,
                        "chunks": count,
                        "gather": if parallel { "parallel" } else { "serial" },
                        "bytes": u.bytes,
                        "regions": u.regions,
                        "submissions": u.chunks,
                        "ring_waits": u.ring_waits,
                        "staging_bytes": staging,
                        "wall_ms": u.wall_ms,
                        "gpu_ms": u.gpu_ms,
                        "gather_ms": u.gather_ms,
                        "wall_mb_per_s": u.wall_mb_per_s(),
                        "device_mb_per_s": u.gpu_mb_per_s(),
                        "gather_mb_per_s": u.gather_mb_per_s(),
                        "host_memcpy_mb_per_s": memcpy,
                    }));
                }
            }
        }
        pb.finish_and_clear();
    }
    Ok(rows)
}

/// The defaults of the `render` bricking flags.
fn default_bricking() -> BrickingArgs {
    use clap::Parser;
    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        b: BrickingArgs,
    }
    Wrap::parse_from(["bench-upload"]).b
}

/// A plain host copy of `n` bytes (median of 3, after a first touch), MB/s.
fn host_memcpy_mb_per_s(n: usize) -> f64 {
    let n = n.max(1);
    let src = vec![1u8; n];
    let mut dst = vec![0u8; n];
    dst.copy_from_slice(std::hint::black_box(&src));
    let mut ms: Vec<f64> = (0..3)
        .map(|_| {
            let t = Instant::now();
            dst.copy_from_slice(std::hint::black_box(&src));
            std::hint::black_box(&dst);
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    n as f64 / 1e3 / median(&mut ms).max(1e-6)
}
