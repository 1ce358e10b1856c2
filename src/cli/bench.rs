//! `sparsevol bench`: the seed's tables 4.2–4.6 (bricking per data set and strategy),
//! reproduced on this machine as a Markdown table and JSON.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use serde_json::{Value, json};

use sparsevol::core::amr::AmrCache;
use sparsevol::core::amr::AmrOptions;
use sparsevol::core::bricking::{self, BrickingOptions, Method};
use sparsevol::core::cost::{self, BoxCost, CostModel, FrameShape};
use sparsevol::core::octree::OctreeOptions;
use sparsevol::core::pyramid::PyramidOptions;
use sparsevol::core::relevance::Relevance;
use sparsevol::core::slice::spacing_for_slices;
use sparsevol::core::{Camera, Orbit, PackOptions, TransferFunction, Volume, datasets};

use super::calibrate::{FrameView, interleaved_frames, open_device};
use super::prepare::{
    COST_MIN_EXTENT, FRAME_SIZE, median, median_prepare, peak_rss_mib, reset_peak_rss, spinner,
    timed_pyramid, timed_slicing,
};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Comma-separated built-in data sets.
    #[arg(long, default_value = "neurons,vessels,molecule,brain")]
    pub datasets: String,
    /// Comma-separated strategies: amr (frame-cost model of the device), amr:lavapipe /
    /// amr:discrete (a built-in cost model), amr:η:m (the seed's rule),
    /// octree:LEAF[:r], full.
    #[arg(
        long,
        default_value = "full,octree:16,octree:32,octree:16:0.5,amr:0.85:8,amr:0.7:4,amr"
    )]
    pub methods: String,
    /// Shrink the data sets by this factor per axis.
    #[arg(long, default_value_t = 1.0, value_parser = super::args::scale, value_name = super::args::SCALE.text)]
    pub scale: f32,
    /// Repetitions per measurement; medians are reported.
    #[arg(long, default_value_t = 5, value_parser = super::args::repeat, value_name = super::args::REPEAT.text)]
    pub repeat: u32,
    /// Write the rows as JSON to this file.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
    /// Write SVG bar charts (texture bytes, bricks, colormap change) into this folder.
    #[arg(long)]
    pub plots: Option<std::path::PathBuf>,
    /// GPU frames per row (median); 0: no frame times.
    #[arg(long, default_value_t = 3)]
    pub frames: u32,
    /// Vulkan device for the frame times: a substring of its name.
    #[arg(long)]
    pub device: Option<String>,
    /// Colormap edits for the incremental colormap-change time (median).
    #[arg(long, default_value_t = 9)]
    pub edits: u32,
}

/// The seed's slice counts per data set.
pub fn default_slices(dataset: &str) -> u32 {
    match dataset {
        "vessels" | "molecule" => 320,
        "brain" => 900,
        _ => 1200,
    }
}

/// The built-in cost model a strategy `amr:NAME` names.
fn builtin_model(name: &str) -> Option<CostModel> {
    match name {
        "lavapipe" => Some(CostModel::lavapipe()),
        "discrete" => Some(CostModel::discrete()),
        _ => None,
    }
}

/// Parses one strategy spec.
pub fn parse_method(spec: &str) -> Result<(String, BrickingOptions)> {
    if let Some(name) = spec
        .strip_prefix("amr:")
        .filter(|n| builtin_model(n).is_some())
    {
        let o = BrickingOptions {
            amr: AmrOptions::cost_model(BoxCost::default(), COST_MIN_EXTENT),
            ..Default::default()
        };
        return Ok((format!("amr:{name}"), o));
    }
    let parts: Vec<&str> = spec.split(':').collect();
    let num = |i: usize, what: &str| -> Result<f64> {
        parts[i]
            .parse::<f64>()
            .with_context(|| format!("strategy `{spec}`: {what} `{}` is not a number", parts[i]))
    };
    let mut o = BrickingOptions::default();
    match parts[0] {
        "full" if parts.len() == 1 => o.method = Method::Full,
        "amr" if parts.len() == 1 || parts.len() == 3 => {
            if parts.len() == 3 {
                o.amr = AmrOptions {
                    efficiency: num(1, "η")? as f32,
                    min_extent: num(2, "m")? as u32,
                    cost: None,
                };
            } else {
                // Weights are set per data set (they depend on its frame shape).
                o.amr = AmrOptions::cost_model(BoxCost::default(), COST_MIN_EXTENT);
            }
        }
        "octree" if parts.len() == 2 || parts.len() == 3 => {
            o.method = Method::Octree;
            o.octree = OctreeOptions {
                leaf_size: num(1, "leaf size")? as u32,
                merge_ratio: if parts.len() == 3 {
                    num(2, "merge ratio")? as f32
                } else {
                    1.0
                },
            };
        }
        _ => bail!(
            "strategy `{spec}`: expected amr[:η:m], amr:lavapipe, amr:discrete, octree:LEAF[:r] or full"
        ),
    }
    // The same ranges as the flags of `stats` (a spec is flags in short).
    super::args::validate_bricking(&o, &format!("strategy `{spec}`"))?;
    Ok((spec.to_string(), o))
}

pub fn run(args: BenchArgs) -> Result<()> {
    anyhow::ensure!(args.repeat >= 1, "--repeat must be at least 1");
    let methods: Vec<(String, BrickingOptions)> = args
        .methods
        .split(',')
        .map(parse_method)
        .collect::<Result<_>>()?;
    let ctx = if args.frames > 0 {
        match open_device(args.device.clone()) {
            Ok(c) => Some(c),
            Err(e) => {
                eprintln!("warning: no frame times ({e:#}); pass --frames 0 to skip them");
                None
            }
        }
    } else {
        None
    };
    let model = match &ctx {
        Some(c) => CostModel::for_device(&c.device_name()),
        None => CostModel::lavapipe(),
    };
    let result = bench_rows(&args, &methods, ctx.as_ref(), &model);
    if let Some(c) = ctx {
        // SAFETY: every renderer and offscreen host made in `bench_rows` is destroyed.
        unsafe { c.destroy() };
    }
    let rows = result?;
    let fit = prediction_fit(&rows);
    if let Some(f) = &fit {
        println!(
            "\npredicted / measured frame: median {:.2} over {} rows; scaled by it, {} within \
             10 % (median error {:.1} %){}",
            f.scale,
            f.rows,
            f.within_10pct,
            100.0 * f.median_error,
            if (f.scale - 1.0).abs() > 0.15 {
                "; `sparsevol calibrate` measures this device's coefficients"
            } else {
                ""
            }
        );
    }
    for line in ratio_lines(&rows, args.frames) {
        println!("{line}");
    }
    if let Some(dir) = &args.plots {
        write_plots(dir, &rows)?;
    }
    if let Some(path) = &args.json {
        let out = json!({ "cost_model": model, "prediction": fit, "rows": rows });
        let text = serde_json::to_string_pretty(&out)?;
        sparsevol::core::output::write_atomic(path, |w| {
            use std::io::Write;
            w.write_all(text.as_bytes())
        })?;
    }
    Ok(())
}

/// How the cost model's predicted frames compare with the measured ones: the model's
/// coefficients belong to one device (built-in ones to the machine they were measured
/// on), so its scale can be off while it still ranks the strategies right.
#[derive(Debug, serde::Serialize)]
struct PredictionFit {
    /// Rows with a measured frame.
    rows: usize,
    /// Median of predicted / measured (the upper one of an even count, as [`median`]).
    scale: f64,
    /// Rows within 10 % of the measured frame once the prediction is divided by `scale`.
    within_10pct: usize,
    /// Median relative error after that division.
    median_error: f64,
}

/// [`PredictionFit`] of the rows that have a measured frame; `None` without any.
fn prediction_fit(rows: &[Value]) -> Option<PredictionFit> {
    let mut ratios: Vec<f64> = rows
        .iter()
        .filter_map(|r| Some(r["predicted_frame_ms"].as_f64()? / r["frame_ms"].as_f64()?))
        .filter(|q| q.is_finite() && *q > 0.0)
        .collect();
    if ratios.is_empty() {
        return None;
    }
    let scale = median(&mut ratios);
    let mut errors: Vec<f64> = ratios.iter().map(|q| (q / scale - 1.0).abs()).collect();
    Some(PredictionFit {
        rows: errors.len(),
        scale,
        within_10pct: errors.iter().filter(|&&e| e < 0.1).count(),
        median_error: median(&mut errors),
    })
}

/// Measures every data set × strategy and prints the Markdown rows.
fn bench_rows(
    args: &BenchArgs,
    methods: &[(String, BrickingOptions)],
    ctx: Option<&sparsevol::gpu::Context>,
    model: &CostModel,
) -> Result<Vec<Value>> {
    let mut rows: Vec<Value> = Vec::new();
    println!(
        "| data set | strategy | levels | bricks | volume % | texture MiB | occupancy % | pyramid ms | colormap change ms (scratch / opacity edit / threshold edit) | slices | slicing ms | polygons | predicted frame ms | frame ms | peak RSS MiB | uncovered | irrelevant/brick |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for name in args.datasets.split(',') {
        let pb = spinner(&format!("generating {name}"));
        let volume = Arc::new(datasets::generate(name, args.scale, 1, &|_, _| {})?);
        let tf = datasets::default_colormap(name, &volume)?;
        pb.finish_and_clear();
        let pb = spinner(&format!("{name}: pyramid"));
        let (pyramid, pyramid_ms) = timed_pyramid(&volume, PyramidOptions::default(), args.repeat)?;
        pb.finish_and_clear();
        let slices = default_slices(name);
        let cam = Camera::orbit(volume.world_bounds(), Orbit::default(), 764.0 / 793.0);
        let delta = spacing_for_slices(volume.world_bounds(), cam.view_dir(), slices);
        let d = volume.dims();
        let cells = [0, 1, 2].map(|a| d[a].saturating_sub(1) as u32);
        let (w, h) = FRAME_SIZE;
        let shape = FrameShape::new(cells, volume.spacing(), slices, w, h);
        // Bricking weighs every view alike; the prediction is for the frame measured.
        let seen = shape.along(volume.world_bounds(), cam.view_dir());
        let edits = colormap_edits(&tf, args.edits.max(1) as usize, 7);
        let thresholds = threshold_edits(&tf, args.edits.max(1) as usize, 7);
        // Every strategy's CPU columns first, then the frames: lavapipe's frames run on
        // the same cores and, measured in between, disturbed the next row's times.
        let mut measured = Vec::new();
        for (label, opts) in methods {
            let pb = spinner(&format!("{name}: {label}"));
            let mut o = *opts;
            o.pack = PackOptions {
                texel_bytes: volume.voxel_type().texel_size() as u32,
                ..o.pack
            };
            // `amr:NAME` bricks with that built-in model; predictions stay the device's.
            let brick_model = label
                .strip_prefix("amr:")
                .and_then(builtin_model)
                .unwrap_or_else(|| model.clone());
            if o.amr.cost.is_some() {
                o.amr.cost = Some(brick_model.weights(&shape));
            }
            // The row's peak is that of its own CPU work (bricking, edits, slicing).
            reset_peak_rss();
            let p = median_prepare(&volume, &pyramid, &tf, &o, args.repeat)?;
            let incremental_ms = incremental_change(&volume, &pyramid, &tf, &edits, &o)?;
            let threshold_ms = incremental_change(&volume, &pyramid, &tf, &thresholds, &o)?;
            let (geo, slice_ms) = timed_slicing(&p, &volume, &cam, delta, args.repeat);
            let rel = Relevance::new(&tf, &pyramid, volume.spacing(), o.alpha_thres);
            let cov = bricking::coverage(&pyramid, &volume, &rel, &p.tree);
            let bricks = p.tree.bricks.len();
            let fragments = seen.fragments(cov.covered_cells);
            let edges = seen.edges(cost::surface(p.tree.bricks.iter().map(|b| &b.cells)));
            let predicted = model.predict(bricks as u64, geo.polygons as u64, fragments, edges);
            let rss = peak_rss_mib();
            pb.finish_and_clear();
            measured.push(CpuColumns {
                rss,
                label,
                o,
                p,
                incremental_ms,
                threshold_ms,
                geo,
                slice_ms,
                cov,
                predicted,
                fragments,
                edges,
            });
        }
        // Every strategy's frames interleaved, round by round: on a shared machine the
        // rounds drift, and a ratio of two strategies' frames is fairer within a round.
        let frames = match ctx {
            Some(c) => {
                let pb = spinner(&format!("{name}: frames"));
                reset_peak_rss();
                let view = FrameView {
                    cam: &cam,
                    delta,
                    size: (w, h),
                };
                let items: Vec<_> = measured.iter().map(|m| (&m.p, view)).collect();
                let times = interleaved_frames(c, &volume, &tf, &items, args.frames)?;
                pb.finish_and_clear();
                Some(times)
            }
            None => None,
        };
        let full_frames = measured
            .iter()
            .position(|m| m.o.method == Method::Full)
            .and_then(|i| Some(&frames.as_ref()?[i].ms));
        // Every strategy's scenes are resident together while the frames are drawn.
        let frames_rss = frames.as_ref().map(|_| peak_rss_mib());
        for (k, m) in measured.iter().enumerate() {
            let (label, o, p, geo, cov) = (m.label, &m.o, &m.p, &m.geo, &m.cov);
            let (incremental_ms, threshold_ms) = (m.incremental_ms, m.threshold_ms);
            let (slice_ms, predicted) = (m.slice_ms, m.predicted);
            let (fragments, edges, rss) = (m.fragments, m.edges, m.rss);
            let bricks = p.tree.bricks.len();
            let frame_ms = frames.as_ref().map(|f| median(&mut f[k].ms.clone()));
            let vs_full = frames
                .as_ref()
                .zip(full_frames)
                .map(|(f, full)| round_ratio(&f[k].ms, full));
            let row = json!({
                "dataset": name, "dims": volume.dims(), "strategy": label, "method": o.method,
                "levels": p.tree.levels, "bricks": bricks,
                "relevant_cells": cov.relevant_cells, "covered_fraction": cov.covered_fraction,
                "uncovered_relevant_cells": cov.uncovered_relevant_cells,
                "irrelevant_covered_cells": cov.irrelevant_covered_cells,
                "atlas": { "count": p.layout.atlases.len(), "dims": p.layout.atlases, "bytes": p.layout.bytes(), "occupancy": p.layout.occupancy(&p.tree.bricks) },
                "pyramid_bytes": pyramid.bytes(),
                "timings_ms": { "pyramid": pyramid_ms, "relevance": p.timings.relevance, "cluster": p.timings.cluster, "pack": p.timings.pack, "prepare": p.timings.total(), "incremental": incremental_ms, "incremental_threshold": threshold_ms, "slice": slice_ms },
                "slice": { "slices": geo.slices, "polygons": geo.polygons, "vertices": geo.vertices },
                "predicted_frame_ms": predicted,
                // The model's inputs beside bricks and polygons, to refit it on real rows.
                "predicted_fragments": fragments, "predicted_edge_pixels": edges,
                "frame_ms": frame_ms, "frame_vs_full": vs_full,
                "frame_rounds_ms": frames.as_ref().map(|f| &f[k].ms),
                "peak_rss_mib": rss, "frames_peak_rss_mib": frames_rss,
                "amr": p.amr_counters,
                "repeat": args.repeat,
            });
            println!(
                "| {name} | {label} | {} | {bricks} | {:.2} | {:.1} | {:.1} | {pyramid_ms:.0} | {:.1} / {incremental_ms:.1} / {threshold_ms:.1} | {slices} | {:.1} | {} | {predicted:.0} | {} | {rss:.0} | {} | {:.0} |",
                p.tree.levels,
                100.0 * cov.covered_fraction,
                p.layout.bytes() as f64 / (1 << 20) as f64,
                100.0 * p.layout.occupancy(&p.tree.bricks),
                p.timings.total(),
                slice_ms,
                geo.polygons,
                frame_ms.map_or("—".to_string(), |f| format!("{f:.0}")),
                cov.uncovered_relevant_cells,
                cov.irrelevant_covered_cells as f64 / bricks.max(1) as f64,
            );
            rows.push(row);
        }
    }
    Ok(rows)
}

/// One line per data set with a full-volume row: every other strategy's frame over the
/// full volume's.
fn ratio_lines(rows: &[Value], frames: u32) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut last = None;
    for r in rows {
        let (Some(name), Some(q)) = (r["dataset"].as_str(), r["frame_vs_full"].as_f64()) else {
            continue;
        };
        if r["method"] == json!(Method::Full) {
            continue;
        }
        let item = format!("{} {q:.3}", r["strategy"].as_str().unwrap_or("?"));
        if last == Some(name) {
            if let Some(l) = out.last_mut() {
                l.push_str(", ");
                l.push_str(&item);
            }
        } else {
            out.push(format!(
                "{name}: frame / full volume's frame, median over {} interleaved rounds: {item}",
                frames.max(1)
            ));
            last = Some(name);
        }
    }
    out
}

/// Median over rounds of `ms[r] / base[r]`: two sets' frames compared round by round.
fn round_ratio(ms: &[f64], base: &[f64]) -> f64 {
    let mut q: Vec<f64> = ms
        .iter()
        .zip(base)
        .filter(|(_, b)| **b > 0.0)
        .map(|(a, b)| a / b)
        .collect();
    if q.is_empty() {
        f64::NAN
    } else {
        median(&mut q)
    }
}

/// One strategy's measurements on the CPU, kept until its frames are drawn.
struct CpuColumns<'a> {
    /// Peak resident MiB during them.
    rss: f64,
    label: &'a str,
    o: BrickingOptions,
    p: bricking::Prepared,
    incremental_ms: f64,
    threshold_ms: f64,
    geo: sparsevol::core::slice::SliceCounts,
    slice_ms: f64,
    cov: bricking::Coverage,
    predicted: f64,
    /// Estimated fragments and outline pixels of the frame (the model's inputs).
    fragments: f64,
    edges: f64,
}

/// Median milliseconds of a colormap change along `edits` (each after the one before,
/// through the incremental path), the first one excluded (it clusters from scratch).
fn incremental_change(
    volume: &Volume,
    pyramid: &sparsevol::core::pyramid::Pyramid,
    base: &TransferFunction,
    edits: &[TransferFunction],
    o: &BrickingOptions,
) -> Result<f64> {
    let mut cache = AmrCache::new();
    bricking::prepare_cached(volume, pyramid, base, o, &mut cache)?;
    let mut times = Vec::new();
    for tf in edits {
        let t = Instant::now();
        bricking::prepare_cached(volume, pyramid, tf, o, &mut cache)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(&mut times))
}

/// A deterministic stream of numbers in `[0, 1)` (an LCG), so that every run edits alike.
fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed;
    move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 33) as f64 / (1u64 << 31) as f64
    }
}

/// `n` colormaps as a user dragging one opacity control makes them: each scales the
/// opacity of a window of 1/20 of the table (placed where the colormap is visible) by a
/// factor in 0.6..1.6, starting from the one before.
pub fn colormap_edits(tf: &TransferFunction, n: usize, seed: u64) -> Vec<TransferFunction> {
    let mut rnd = uniform(seed);
    let mut table = tf.table().to_vec();
    let visible: Vec<usize> = (0..table.len()).filter(|&i| table[i][3] > 0.0).collect();
    let width = (table.len() / 20).max(1);
    let mut out = Vec::new();
    for _ in 0..n {
        let c = if visible.is_empty() {
            (rnd() * table.len() as f64) as usize
        } else {
            visible[(rnd() * visible.len() as f64) as usize % visible.len()]
        };
        let f = 0.6 + rnd() as f32;
        for e in &mut table[c.saturating_sub(width / 2)..(c + width / 2 + 1).min(tf.table().len())]
        {
            e[3] = (e[3] * f).min(1.0);
        }
        out.push(TransferFunction::from_table(
            tf.domain(),
            table.clone(),
            tf.interpolation(),
        ));
    }
    out
}

/// `n` colormaps as a user dragging where the colormap starts to show makes them: each
/// moves the start of `tf`'s opacity ramp (its first entry with a tenth of the largest
/// opacity) by up to 1/20 of the table either way (entries below it hidden, those it
/// uncovers given its opacity), so that relevance changes in a band of values at the
/// structures' edges, which every box there contains.
pub fn threshold_edits(tf: &TransferFunction, n: usize, seed: u64) -> Vec<TransferFunction> {
    let mut rnd = uniform(seed);
    let base = tf.table();
    let top = base.iter().map(|e| e[3]).fold(0.0f32, f32::max);
    let Some(first) = base.iter().position(|e| top > 0.0 && e[3] >= 0.1 * top) else {
        return colormap_edits(tf, n, seed);
    };
    let width = (base.len() / 20).max(1) as f64;
    (0..n)
        .map(|_| {
            let shift = ((2.0 * rnd() - 1.0) * width).round() as isize;
            let start = (first as isize + shift).clamp(0, base.len() as isize - 1) as usize;
            let mut table = base.to_vec();
            for (i, e) in table.iter_mut().enumerate() {
                if i < start {
                    e[3] = 0.0;
                } else if i < first {
                    e[3] = base[first][3];
                }
            }
            TransferFunction::from_table(tf.domain(), table, tf.interpolation())
        })
        .collect()
}

/// File name, title, unit, and the value of a row.
type Figure = (&'static str, &'static str, &'static str, fn(&Value) -> f64);

/// Bar charts of the rows: one file per figure.
fn write_plots(dir: &std::path::Path, rows: &[Value]) -> Result<()> {
    use super::plot::{Bar, bar_chart};
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let figures: [Figure; 5] = [
        ("texture.svg", "Atlas texture after packing", "MiB", |r| {
            r["atlas"]["bytes"].as_f64().unwrap_or(0.0) / (1u64 << 20) as f64
        }),
        ("bricks.svg", "Bricks", "bricks", |r| {
            r["bricks"].as_f64().unwrap_or(0.0)
        }),
        (
            "colormap_change.svg",
            "Relevance + clustering + packing after a colormap change",
            "ms",
            |r| r["timings_ms"]["prepare"].as_f64().unwrap_or(0.0),
        ),
        (
            "frame.svg",
            "GPU frame (slicing + draw), measured",
            "ms",
            |r| r["frame_ms"].as_f64().unwrap_or(0.0),
        ),
        (
            "predicted_frame.svg",
            "GPU frame predicted by the cost model",
            "ms",
            |r| r["predicted_frame_ms"].as_f64().unwrap_or(0.0),
        ),
    ];
    for (file, title, unit, value) in figures {
        let bars: Vec<Bar> = rows
            .iter()
            .map(|r| Bar {
                group: r["dataset"].as_str().unwrap_or("?").to_string(),
                series: r["strategy"].as_str().unwrap_or("?").to_string(),
                value: value(r),
            })
            .collect();
        let path = dir.join(file);
        let svg = bar_chart(title, unit, &bars);
        sparsevol::core::output::write_atomic(&path, |w| {
            use std::io::Write;
            w.write_all(svg.as_bytes())
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The scale is the median ratio; errors are counted after dividing by it; rows
    /// without a frame are left out.
    #[test]
    fn prediction_fit_scales_by_the_median_ratio() {
        let row = |p: f64, m: Option<f64>| json!({ "predicted_frame_ms": p, "frame_ms": m });
        let rows = [
            row(20.0, Some(10.0)),
            row(42.0, Some(20.0)),
            row(60.0, Some(30.0)),
            row(100.0, Some(25.0)),
            row(5.0, None),
        ];
        let f = prediction_fit(&rows).unwrap();
        assert_eq!(f.rows, 4);
        assert!((f.scale - 2.1).abs() < 1e-9, "{}", f.scale);
        assert_eq!(f.within_10pct, 3);
        assert!(prediction_fit(&rows[4..]).is_none());
    }
}
