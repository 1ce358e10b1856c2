//! `sparsevol stats`: what a bricking strategy makes of a data set — the seed's tables.

use anyhow::Result;
use clap::Args;
use serde_json::json;

use sparsevol::core::bricking;
use sparsevol::core::relevance::Relevance;
use sparsevol::core::slice::spacing_for_slices;
use sparsevol::core::{Camera, Orbit};

use sparsevol::core::cost::{self, FrameShape};

use super::prepare::{BrickingArgs, FRAME_SIZE, prepare, spinner, timed_slicing};
use super::source::{SourceArgs, TfArgs};

#[derive(Args, Debug)]
pub struct StatsArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    #[command(flatten)]
    pub tf: TfArgs,
    #[command(flatten)]
    pub bricking: BrickingArgs,
    /// Slices through the volume for the slicing figures.
    #[arg(long, default_value_t = 1200, value_parser = super::args::slices, value_name = super::args::SLICES.text)]
    pub slices: u32,
    /// Camera for the slicing figures: azimuth, elevation (degrees), distance (diagonals).
    #[arg(long, default_value = "30,20,1.6", allow_hyphen_values = true, value_parser = super::args::camera, value_name = super::args::CAMERA_TEXT)]
    pub camera: String,
    /// Run pyramid and colormap change this many times and report medians.
    #[arg(long, default_value_t = 1, value_parser = super::args::repeat, value_name = super::args::REPEAT.text)]
    pub repeat: u32,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: StatsArgs) -> Result<()> {
    anyhow::ensure!(args.slices > 0, "--slices must be at least 1");
    let orbit = Orbit::parse(&args.camera)?;
    // The cost model assumes the frames these statistics describe.
    let mut bricking = args.bricking.clone();
    bricking.slices_hint = Some(args.slices);
    // Chunked inputs read only the chunks the colormap needs (super::lazy).
    let (loaded, scene, chunks) = match args.source.chunked()? {
        Some(c) => {
            let tf = args.tf.resolve(&c.empty_loaded()?)?;
            let (scene, loaded, report) = c.prepare(tf, &bricking)?;
            (loaded, scene, Some(report))
        }
        None => {
            let loaded = args.source.load_for_bricking(&args.bricking)?;
            let tf = args.tf.resolve(&loaded)?;
            let scene = prepare(&loaded, tf, &bricking, args.repeat)?;
            (loaded, scene, None)
        }
    };
    let v = &loaded.volume;
    let p = &scene.prepared;
    // Slicing is only counted here (no frame's geometry is held): the cap alone.
    super::prepare::check_slice_cap(v, args.slices, None)?;

    let pb = spinner("coverage statistics");
    let rel = Relevance::new(
        &scene.tf,
        &scene.pyramid,
        v.spacing(),
        scene.options.alpha_thres,
    );
    let cov = bricking::coverage(&scene.pyramid, v, &rel, &p.tree);
    pb.finish_and_clear();

    let cam = Camera::orbit(v.world_bounds(), orbit, 764.0 / 793.0);
    let delta = spacing_for_slices(v.world_bounds(), cam.view_dir(), args.slices);
    let (geo, slice_ms) = timed_slicing(p, v, &cam, delta, args.repeat);

    let bricks = p.tree.bricks.len();
    let model = bricking.cost_model();
    let d = v.dims();
    let cells = [0, 1, 2].map(|a| d[a].saturating_sub(1) as u32);
    let (fw, fh) = FRAME_SIZE;
    let shape = FrameShape::new(cells, v.spacing(), args.slices, fw, fh)
        .along(v.world_bounds(), cam.view_dir());
    let predicted_ms = model.predict(
        bricks as u64,
        geo.polygons as u64,
        shape.fragments(cov.covered_cells),
        shape.edges(cost::surface(p.tree.bricks.iter().map(|b| &b.cells))),
    );
    let prep_ms = p.timings.relevance + p.timings.cluster + p.timings.pack;
    let gbps = v.bytes() as f64 / (scene.pyramid_ms * 1e-3) / 1e9;
    let mut out = json!({
        "dataset": loaded.name,
        "dims": v.dims(),
        "voxel_type": v.voxel_type(),
        "method": scene.options.method,
        "levels": p.tree.levels,
        "bricks": bricks,
        "cells": cov.cells,
        "relevant_cells": cov.relevant_cells,
        "relevant_fraction": cov.relevant_cells as f64 / cov.cells.max(1) as f64,
        "covered_cells": cov.covered_cells,
        "covered_fraction": cov.covered_fraction,
        "uncovered_relevant_cells": cov.uncovered_relevant_cells,
        "irrelevant_covered_cells": cov.irrelevant_covered_cells,
        "irrelevant_per_brick": cov.irrelevant_covered_cells as f64 / bricks.max(1) as f64,
        "atlas": {
            "count": p.layout.atlases.len(),
            "dims": p.layout.atlases,
            "bytes": p.layout.bytes(),
            "occupancy": p.layout.occupancy(&p.tree.bricks),
        },
        "pyramid": { "levels": scene.pyramid.levels.len(), "bytes": scene.pyramid.bytes(), "gb_per_s": gbps },
        "amr": p.amr_counters,
        "cost_model": model,
        "predicted_frame_ms": predicted_ms,
        "timings_ms": {
            "pyramid": scene.pyramid_ms,
            "relevance": p.timings.relevance,
            "cluster": p.timings.cluster,
            "pack": p.timings.pack,
            "prepare": prep_ms,
            "repeat": args.repeat,
            "slice": slice_ms,
        },
        "slice": { "slices": geo.slices, "polygons": geo.polygons, "vertices": geo.vertices, "spacing": delta },
    });
    if let Some(c) = &chunks {
        out["chunks"] = c.0.clone();
        out["peak_rss_mib"] = json!(super::prepare::peak_rss_mib());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    if let Some(c) = &chunks {
        println!("chunks              {}", c.line());
    }
    let d = v.dims();
    println!(
        "data set            {} ({}x{}x{} {})",
        loaded.name,
        d[0],
        d[1],
        d[2],
        v.voxel_type()
    );
    println!("method              {}", scene.options.method);
    println!("levels              {}", p.tree.levels);
    println!("bricks              {bricks}");
    println!(
        "relevant cells      {} of {} ({:.3} %)",
        cov.relevant_cells,
        cov.cells,
        100.0 * cov.relevant_cells as f64 / cov.cells.max(1) as f64
    );
    println!(
        "covered             {:.3} % of the volume",
        100.0 * cov.covered_fraction
    );
    println!("uncovered relevant  {}", cov.uncovered_relevant_cells);
    println!(
        "irrelevant covered  {} ({:.0} per brick)",
        cov.irrelevant_covered_cells,
        cov.irrelevant_covered_cells as f64 / bricks.max(1) as f64
    );
    let atlas_dims: Vec<String> = p
        .layout
        .atlases
        .iter()
        .map(|a| format!("{}x{}x{}", a[0], a[1], a[2]))
        .collect();
    println!(
        "atlas               {} ({}), {:.1} MiB, occupancy {:.1} %",
        p.layout.atlases.len(),
        atlas_dims.join(", "),
        p.layout.bytes() as f64 / (1 << 20) as f64,
        100.0 * p.layout.occupancy(&p.tree.bricks)
    );
    println!(
        "pyramid             {:.1} ms ({gbps:.2} GB/s)",
        scene.pyramid_ms
    );
    println!(
        "colormap change     {prep_ms:.2} ms (relevance {:.2}, cluster {:.2}, pack {:.2})",
        p.timings.relevance, p.timings.cluster, p.timings.pack
    );
    if let Some(c) = &p.amr_counters {
        let levels = scene.pyramid.levels.len().min(c.levels.len());
        println!(
            "AMR cuts            min extent {} (relevant density {:.3})",
            c.min_extent, c.density
        );
        println!("AMR per level       cells inspected, CPU ms tagging / clustering");
        for (l, at) in c.levels[..levels].iter().enumerate() {
            println!(
                "  level {l:<11} {}, {:.2} / {:.2}",
                at.inspected_cells, at.relevance_ms, at.cluster_ms
            );
        }
    }
    println!(
        "predicted frame     {predicted_ms:.1} ms ({} cost model, {}x{})",
        model.device, fw, fh
    );
    println!(
        "slicing             {slice_ms:.2} ms: {} slices, {} polygons, {} vertices",
        geo.slices, geo.polygons, geo.vertices
    );
    Ok(())
}
