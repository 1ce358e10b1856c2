//! One entry point over the three strategies: colormap → relevance → bricks in a tree →
//! atlas layout, with the timings and coverage statistics the reports need.

use std::time::Instant;

use super::amr::{self, AmrCache, AmrCounters, AmrOptions};
use super::brick::{BrickTree, CellBox};
use super::error::Result;
use super::full;
use super::octree::{self, OctreeOptions};
use super::pack::{self, AtlasLayout, PackOptions};
use super::pyramid::Pyramid;
use super::relevance::Relevance;
use super::transfer::TransferFunction;
use super::volume::Volume;

/// Which bricking strategy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    Amr,
    Octree,
    Full,
}

impl std::str::FromStr for Method {
    type Err = super::error::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "amr" => Ok(Method::Amr),
            "octree" => Ok(Method::Octree),
            "full" | "standard" => Ok(Method::Full),
            _ => Err(super::error::Error::invalid(
                "method",
                format!("`{s}`; expected amr, octree or full"),
            )),
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Method::Amr => "amr",
            Method::Octree => "octree",
            Method::Full => "full",
        })
    }
}

/// All knobs of bricking and packing.
#[derive(Clone, Copy, Debug)]
pub struct BrickingOptions {
    pub method: Method,
    pub alpha_thres: f32,
    pub amr: AmrOptions,
    pub octree: OctreeOptions,
    pub pack: PackOptions,
}

impl Default for BrickingOptions {
    fn default() -> Self {
        BrickingOptions {
            method: Method::Amr,
            alpha_thres: super::relevance::DEFAULT_ALPHA_THRES,
            amr: AmrOptions::default(),
            octree: OctreeOptions::default(),
            pack: PackOptions::default(),
        }
    }
}

/// Milliseconds per stage of a colormap change.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct PrepareTimings {
    /// Relevance evaluation. AMR tags and clusters in parallel; its wall time is split
    /// between `relevance` and `cluster` in proportion to their CPU times.
    pub relevance: f64,
    /// Clustering / tree building, relevance excluded.
    pub cluster: f64,
    pub pack: f64,
}

impl PrepareTimings {
    /// Milliseconds of the whole colormap change.
    pub fn total(&self) -> f64 {
        self.relevance + self.cluster + self.pack
    }
}

/// Bricks, their tree and their atlas layout for one colormap.
#[derive(Clone, Debug)]
pub struct Prepared {
    pub tree: BrickTree,
    pub layout: AtlasLayout,
    pub timings: PrepareTimings,
    pub amr_counters: Option<AmrCounters>,
}

/// Runs relevance, bricking and packing: the path a colormap change takes (the pyramid
/// is reused).
pub fn prepare(
    volume: &Volume,
    pyramid: &Pyramid,
    tf: &TransferFunction,
    opts: &BrickingOptions,
) -> Result<Prepared> {
    prepare_cached(volume, pyramid, tf, opts, &mut AmrCache::one_shot())
}

/// [`prepare`] for a colormap change after another: the AMR hierarchy reuses the
/// subtrees of `cache` that the change cannot reach (see [`AmrCache`]), and `cache`
/// then holds this colormap's. The result equals [`prepare`]'s exactly.
pub fn prepare_cached(
    volume: &Volume,
    pyramid: &Pyramid,
    tf: &TransferFunction,
    opts: &BrickingOptions,
    cache: &mut AmrCache,
) -> Result<Prepared> {
    let relevance = Relevance::new(tf, pyramid, volume.spacing(), opts.alpha_thres);
    prepare_with(volume, pyramid, &relevance, opts, cache)
}

/// [`prepare_cached`] with the relevance test given (e.g. the union over the channels
/// of a stack, on a pyramid of tags: [`super::channels::prepare`]). `cache` must only
/// ever have seen this pyramid and relevance pairing.
pub fn prepare_with(
    volume: &Volume,
    pyramid: &Pyramid,
    relevance: &Relevance,
    opts: &BrickingOptions,
    cache: &mut AmrCache,
) -> Result<Prepared> {
    let mut timings = PrepareTimings::default();
    // A brick's atlas box is its samples plus the ghost margin on both sides.
    let limit = full::BrickLimit {
        max_extent: opts
            .pack
            .max_extent
            .saturating_sub(2 * opts.pack.margin)
            .max(2),
        budget_bytes: opts.pack.budget_bytes,
        texel_bytes: opts.pack.texel_bytes,
    };
    let t = Instant::now();
    let mut amr_counters = None;
    let mut tree = match opts.method {
        Method::Amr => {
            let r = amr::build_cached(pyramid, volume, relevance, opts.amr, cache);
            // Wall time split between the stages in proportion to their CPU time.
            let wall = t.elapsed().as_secs_f64() * 1e3;
            let cpu = r.counters.relevance_ms + r.counters.cluster_ms;
            timings.relevance = if cpu > 0.0 {
                wall * r.counters.relevance_ms / cpu
            } else {
                0.0
            };
            amr_counters = Some(r.counters);
            r.tree
        }
        Method::Octree => octree::build(pyramid, volume, relevance, opts.octree)?,
        Method::Full => full::build(pyramid.finest().dims, limit),
    };
    full::split_oversized(&mut tree, limit);
    timings.cluster = t.elapsed().as_secs_f64() * 1e3 - timings.relevance;
    let t = Instant::now();
    let layout = match cache.packed.take() {
        Some((bricks, o, layout)) if o == opts.pack && bricks == tree.bricks => layout,
        _ => pack::pack(&tree.bricks, opts.pack)?,
    };
    if !cache.is_one_shot() {
        cache.packed = Some((tree.bricks.clone(), opts.pack, layout.clone()));
    }
    timings.pack = t.elapsed().as_secs_f64() * 1e3;
    Ok(Prepared {
        tree,
        layout,
        timings,
        amr_counters,
    })
}

/// Coverage of the relevant cells by a tree's bricks.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Coverage {
    pub cells: u64,
    pub relevant_cells: u64,
    pub covered_cells: u64,
    pub covered_fraction: f64,
    pub uncovered_relevant_cells: u64,
    pub irrelevant_covered_cells: u64,
    /// Cells covered by more than one brick (0 when bricks are disjoint).
    pub overlapping_cells: u64,
}

/// Whole-volume coverage statistics (a separate pass, outside the colormap-change path),
/// one band of rows of a z-layer of finest cells at a time, so that it needs memory for
/// a band (about [`COVERAGE_BAND_CELLS`] cells per worker), not a layer or the volume.
pub fn coverage(
    pyramid: &Pyramid,
    volume: &Volume,
    relevance: &Relevance,
    tree: &BrickTree,
) -> Coverage {
    coverage_in_bands(pyramid, volume, relevance, tree, COVERAGE_BAND_CELLS)
}

/// Finest cells per band of [`coverage`]: small beside any volume worth measuring, large
/// enough that a band's per-call overhead is negligible.
pub const COVERAGE_BAND_CELLS: usize = 1 << 16;

fn coverage_in_bands(
    pyramid: &Pyramid,
    volume: &Volume,
    relevance: &Relevance,
    tree: &BrickTree,
    band_cells: usize,
) -> Coverage {
    use rayon::prelude::*;
    let finest = pyramid.finest();
    let [nx, ny, nz] = finest.dims;
    let last = pyramid.levels.len() - 1;
    let rows = (band_cells / nx.max(1) as usize).max(1) as u32;
    let per_layer: Vec<Coverage> = (0..nz)
        .into_par_iter()
        .map(|k| {
            let in_layer: Vec<&CellBox> = tree
                .bricks
                .iter()
                .map(|b| &b.cells)
                .filter(|c| c.lo[2] <= k && k < c.hi[2])
                .collect();
            let mut cov = Coverage::default();
            let mut count = Vec::new();
            for j0 in (0..ny).step_by(rows as usize) {
                let j1 = (j0 + rows).min(ny);
                let band = CellBox::new([0, j0, k], [nx, j1, k + 1]);
                let tags = relevance.tags(pyramid, volume, last, &band);
                count.clear();
                count.resize(tags.len(), 0u8);
                for c in in_layer.iter().filter(|c| c.lo[1] < j1 && j0 < c.hi[1]) {
                    for j in c.lo[1].max(j0)..c.hi[1].min(j1) {
                        let row = (c.lo[0] + nx * (j - j0)) as usize;
                        for x in &mut count[row..row + c.size()[0] as usize] {
                            *x = x.saturating_add(1);
                        }
                    }
                }
                cov.cells += tags.len() as u64;
                for (&t, &n) in tags.iter().zip(&count) {
                    cov.relevant_cells += t as u64;
                    cov.covered_cells += (n > 0) as u64;
                    cov.uncovered_relevant_cells += (t && n == 0) as u64;
                    cov.irrelevant_covered_cells += (!t && n > 0) as u64;
                    cov.overlapping_cells += (n > 1) as u64;
                }
            }
            cov
        })
        .collect();
    let mut cov = Coverage::default();
    for c in per_layer {
        cov.cells += c.cells;
        cov.relevant_cells += c.relevant_cells;
        cov.covered_cells += c.covered_cells;
        cov.uncovered_relevant_cells += c.uncovered_relevant_cells;
        cov.irrelevant_covered_cells += c.irrelevant_covered_cells;
        cov.overlapping_cells += c.overlapping_cells;
    }
    cov.covered_fraction = cov.covered_cells as f64 / cov.cells.max(1) as f64;
    cov
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::datasets;
    use crate::core::pyramid::PyramidOptions;

    /// Banding is only a memory bound: bands of one row, of a few rows and of whole
    /// layers count the same cells (overlapping octree bricks included).
    #[test]
    fn coverage_does_not_depend_on_the_band() {
        let v = datasets::generate("neurons", 0.12, 3, &|_, _| {}).unwrap();
        let pyr = Pyramid::build(&v, PyramidOptions::default(), &|_, _| {}).unwrap();
        let tf = datasets::default_colormap("neurons", &v).unwrap();
        for method in [Method::Amr, Method::Octree, Method::Full] {
            let opts = BrickingOptions {
                method,
                ..Default::default()
            };
            let p = prepare(&v, &pyr, &tf, &opts).unwrap();
            let rel = Relevance::new(&tf, &pyr, v.spacing(), opts.alpha_thres);
            let whole = coverage_in_bands(&pyr, &v, &rel, &p.tree, usize::MAX);
            assert!(
                whole.relevant_cells > 0 && whole.covered_cells > 0,
                "{whole:?}"
            );
            assert_eq!(
                whole.cells,
                pyr.finest().dims.iter().map(|&n| n as u64).product::<u64>()
            );
            for band in [
                1,
                3 * pyr.finest().dims[0] as usize + 5,
                COVERAGE_BAND_CELLS,
            ] {
                let banded = coverage_in_bands(&pyr, &v, &rel, &p.tree, band);
                assert_eq!(banded, whole, "{method:?}, band {band}");
            }
        }
    }
}
