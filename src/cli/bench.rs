//! `sparsevol bench`: the seed's tables 4.2–4.6 (bricking per data set and strategy),
//! reproduced on this machine as a Markdown table and JSON.

use anyhow::{Context, Result, bail};
use clap::Args;
use serde_json::{Value, json};

use sparsevol::core::amr::AmrOptions;
use sparsevol::core::bricking::{self, BrickingOptions, Method};
use sparsevol::core::octree::OctreeOptions;
use sparsevol::core::pyramid::PyramidOptions;
use sparsevol::core::relevance::Relevance;
use sparsevol::core::slice::spacing_for_slices;
use sparsevol::core::{Camera, Orbit, PackOptions, datasets};

use super::prepare::{median_prepare, spinner, timed_pyramid, timed_slicing};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Comma-separated built-in data sets.
    #[arg(long, default_value = "neurons,vessels,molecule,brain")]
    pub datasets: String,
    /// Comma-separated strategies: amr[:η:m], octree:LEAF[:r], full.
    #[arg(
        long,
        default_value = "full,octree:16,octree:32,octree:16:0.5,amr,amr:0.7:4"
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
}

/// The seed's slice counts per data set.
pub fn default_slices(dataset: &str) -> u32 {
    match dataset {
        "vessels" | "molecule" => 320,
        "brain" => 900,
        _ => 1200,
    }
}

/// Parses one strategy spec.
pub fn parse_method(spec: &str) -> Result<(String, BrickingOptions)> {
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
                };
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
        _ => bail!("strategy `{spec}`: expected amr[:η:m], octree:LEAF[:r] or full"),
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
    let mut rows: Vec<Value> = Vec::new();
    println!(
        "| data set | strategy | levels | bricks | volume % | texture MiB | occupancy % | pyramid ms | colormap change ms | slices | slicing ms | polygons | uncovered | irrelevant/brick |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for name in args.datasets.split(',') {
        let pb = spinner(&format!("generating {name}"));
        let volume = datasets::generate(name, args.scale, 1, &|_, _| {})?;
        let tf = datasets::default_colormap(name, &volume)?;
        pb.finish_and_clear();
        let pb = spinner(&format!("{name}: pyramid"));
        let (pyramid, pyramid_ms) = timed_pyramid(&volume, PyramidOptions::default(), args.repeat)?;
        pb.finish_and_clear();
        let slices = default_slices(name);
        let cam = Camera::orbit(volume.world_bounds(), Orbit::default(), 764.0 / 793.0);
        let delta = spacing_for_slices(volume.world_bounds(), cam.view_dir(), slices);
        for (label, opts) in &methods {
            let pb = spinner(&format!("{name}: {label}"));
            let mut o = *opts;
            o.pack = PackOptions {
                texel_bytes: volume.voxel_type().texel_size() as u32,
                ..o.pack
            };
            let p = median_prepare(&volume, &pyramid, &tf, &o, args.repeat)?;
            let (geo, slice_ms) = timed_slicing(&p, &volume, &cam, delta, args.repeat);
            let rel = Relevance::new(&tf, &pyramid, volume.spacing(), o.alpha_thres);
            let cov = bricking::coverage(&pyramid, &rel, &p.tree);
            pb.finish_and_clear();
            let bricks = p.tree.bricks.len();
            let row = json!({
                "dataset": name, "dims": volume.dims(), "strategy": label, "method": o.method,
                "levels": p.tree.levels, "bricks": bricks,
                "relevant_cells": cov.relevant_cells, "covered_fraction": cov.covered_fraction,
                "uncovered_relevant_cells": cov.uncovered_relevant_cells,
                "irrelevant_covered_cells": cov.irrelevant_covered_cells,
                "atlas": { "count": p.layout.atlases.len(), "dims": p.layout.atlases, "bytes": p.layout.bytes(), "occupancy": p.layout.occupancy(&p.tree.bricks) },
                "timings_ms": { "pyramid": pyramid_ms, "relevance": p.timings.relevance, "cluster": p.timings.cluster, "pack": p.timings.pack, "prepare": p.timings.total(), "slice": slice_ms },
                "slice": { "slices": geo.slices, "polygons": geo.polygons, "vertices": geo.vertices.len() },
                "repeat": args.repeat,
            });
            println!(
                "| {name} | {label} | {} | {bricks} | {:.2} | {:.1} | {:.1} | {pyramid_ms:.0} | {:.1} | {slices} | {:.1} | {} | {} | {:.0} |",
                p.tree.levels,
                100.0 * cov.covered_fraction,
                p.layout.bytes() as f64 / (1 << 20) as f64,
                100.0 * p.layout.occupancy(&p.tree.bricks),
                p.timings.total(),
                slice_ms,
                geo.polygons,
                cov.uncovered_relevant_cells,
                cov.irrelevant_covered_cells as f64 / bricks.max(1) as f64,
            );
            rows.push(row);
        }
    }
    if let Some(dir) = &args.plots {
        write_plots(dir, &rows)?;
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&rows)?;
        sparsevol::core::output::write_atomic(path, |w| {
            use std::io::Write;
            w.write_all(text.as_bytes())
        })?;
    }
    Ok(())
}

/// File name, title, unit, and the value of a row.
type Figure = (&'static str, &'static str, &'static str, fn(&Value) -> f64);

/// Bar charts of the rows: one file per figure.
fn write_plots(dir: &std::path::Path, rows: &[Value]) -> Result<()> {
    use super::plot::{Bar, bar_chart};
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let figures: [Figure; 3] = [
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
