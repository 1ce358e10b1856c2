//! Built-in data sets (SPEC §10): deterministic generators and their default colormaps.
//!
//! Every generator is a pure function of `(name, scale, seed)`. Geometry (tubes, balls,
//! masks, noise lattices) is defined in the *full-size frame* — coordinates in voxels of
//! the full-size grid — and a scaled volume samples that same geometry on a coarser
//! grid, so `--scale 0.25` looks like a small version of the full data set. Only the
//! anti-aliasing edge width grows to at least one scaled voxel, so thin structures stay
//! connected instead of breaking into dots.
//!
//! Randomness comes from a splitmix64 stream seeded per data set (geometry, drawn
//! serially) and from a stateless hash of `(seed, sample index)` (per-voxel noise, safe
//! to evaluate in parallel). Shapes are combined with `max`, which is
//! order-independent, so the parallel rasteriser gives identical bytes on every run.
//!
//! All data sets use spacing 1,1,1 (neurons too: its trees lie mostly in the thin
//! 200-sample slab, so no anisotropy is needed to look like an optical section).
//!
//! | name | dims | type | what | relevant cells, full size, seed 1 (target) |
//! |---|---|---|---|---|
//! | `neurons` | 654×993×200 | u8 | 5 somata with tapering branching neurites (r ≈ 0.8–2.3), boutons, noise floor ≤ 24 | 0.15 % (0.1–0.2 %) |
//! | `vessels` | 528×574×700 | u8 | 3 trees, Murray's-law bifurcations from r = 16 down to capillaries r ≈ 0.8 | 1.15 % (1.2 %) |
//! | `molecule` | 185×202×157 | u8 | 15 clusters of C/N/O/S atoms, one homogeneous value per type, sharp edges | 13.5 % (14 %) |
//! | `brain` | 749×495×100 | u8 | three-lobed mask filled with fBm tissue and surface-parallel folds | 22.8 % (23 %) |
//! | `peak` | 256³ | f32 | 1/(‖x‖² + 10⁻³) on [−1,1]³ | 0.2 % (—) |
//! | `blackholes` | 512³ | f32 | Σ m/(r + ε)·(1 + ½ sin(ωr + φ)) over 7 potentials | 1.8 % (—) |
//!
//! Over seeds 1–5 the fractions vary by up to about ±15 % (neurons 0.14–0.19 %,
//! vessels 1.10–1.33 %, molecule 13.5–17.5 %, brain 22.3–24.7 %). `examples/datasets.rs`
//! measures them and writes preview images.

use std::f32::consts::TAU;
use std::sync::atomic::{AtomicU64, Ordering};

use glam::{Quat, Vec3};
use rayon::prelude::*;

use super::error::{Error, Result};
use super::transfer::{ControlPoint, MAX_ENTRIES, TransferFunction};
use super::volume::{Volume, VoxelData};

/// Names of the built-in data sets, in the order of SPEC §10's table.
pub const NAMES: &[&str] = &[
    "neurons",
    "vessels",
    "molecule",
    "brain",
    "peak",
    "blackholes",
];

/// Full-size sample dims of data set `name`.
pub fn full_dims(name: &str) -> Result<[usize; 3]> {
    Ok(match name {
        "neurons" => [654, 993, 200],
        "vessels" => [528, 574, 700],
        "molecule" => [185, 202, 157],
        "brain" => [749, 495, 100],
        "peak" => [256, 256, 256],
        "blackholes" => [512, 512, 512],
        other => return Err(unknown(other)),
    })
}

/// Sample dims of data set `name` at `scale`: `round(full × scale)` per axis, at least 8.
pub fn dims_at(name: &str, scale: f32) -> Result<[usize; 3]> {
    check_scale(scale)?;
    let full = full_dims(name)?;
    Ok(full.map(|n| ((n as f64 * scale as f64).round() as usize).clamp(8, n)))
}

/// Generates data set `name` (one of [`NAMES`]) at `scale` (0 < scale ≤ 1) from `seed`.
///
/// `progress(done, total)` is called from worker threads as z-slices complete; pass
/// `&|_, _| {}` when not needed. The same arguments always give identical samples.
pub fn generate(
    name: &str,
    scale: f32,
    seed: u64,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Volume> {
    let dims = dims_at(name, scale)?;
    let grid = Grid::new(dims, full_dims(name)?);
    // The memory gate, as the readers do it: the samples and what the caller plans for
    // them (`budget::with_plan`), before anything is generated.
    let float = matches!(name, "peak" | "blackholes");
    let count = dims.iter().map(|&n| n as u64).product::<u64>();
    super::budget::Estimate::default()
        .with("samples", count * if float { 4 } else { 1 })
        .with("generator", GENERATOR_BYTES)
        .and(super::budget::planned(dims))
        .check(&format!(
            "generating {name} ({}x{}x{} {})",
            dims[0],
            dims[1],
            dims[2],
            if float { "f32" } else { "u8" }
        ))?;
    let data = match name {
        "neurons" => VoxelData::U8(neurons(&grid, seed, progress)),
        "vessels" => VoxelData::U8(vessels(&grid, seed, progress)),
        "molecule" => VoxelData::U8(molecule(&grid, seed, progress)),
        "brain" => VoxelData::U8(brain(&grid, seed, progress)),
        "peak" => VoxelData::F32(peak(&grid, progress)),
        "blackholes" => VoxelData::F32(blackholes(&grid, seed, progress)),
        other => return Err(unknown(other)),
    };
    Volume::new(dims, [1.0; 3], data)
}

/// Working memory of a generator besides the samples and its workers' rows: the
/// shape lists of neurons and vessels (full-frame geometry, the same at every scale)
/// and their per-block index. A bound, checked by `tests/budget_alloc.rs`.
pub const GENERATOR_BYTES: u64 = 16 << 20;

/// The colormap data set `name` is meant to be viewed with. For the u8 data sets it is
/// fixed in data units (tuned so that the relevant-cell fraction at `α_thres = 0.03`
/// lands near SPEC §10's target); for `peak` and `blackholes` it is a smooth
/// logarithmic ramp over `volume`'s range.
pub fn default_colormap(name: &str, volume: &Volume) -> Result<TransferFunction> {
    if name == super::sparsegen::NAME {
        return Ok(super::sparsegen::SparseTubes::colormap());
    }
    let p = |value: f32, r: f32, g: f32, b: f32, a: f32| ControlPoint {
        value,
        rgba: [r, g, b, a],
    };
    let points: Vec<ControlPoint> = match name {
        // Fluorescence look: the noise floor (≤ 25) is fully transparent.
        "neurons" => vec![
            p(0.0, 0.0, 0.0, 0.0, 0.0),
            p(36.0, 0.05, 0.3, 0.1, 0.0),
            p(70.0, 0.2, 0.8, 0.35, 0.25),
            p(140.0, 0.6, 1.0, 0.4, 0.6),
            p(255.0, 1.0, 1.0, 0.8, 0.95),
        ],
        // Dark red vessel walls, bright orange-white lumen.
        "vessels" => vec![
            p(0.0, 0.0, 0.0, 0.0, 0.0),
            p(40.0, 0.4, 0.0, 0.0, 0.0),
            p(90.0, 0.7, 0.1, 0.05, 0.2),
            p(170.0, 1.0, 0.45, 0.15, 0.6),
            p(255.0, 1.0, 0.95, 0.8, 0.9),
        ],
        // One colour per atom type (C 90, N 140, O 190, S 240), semi-transparent.
        "molecule" => vec![
            p(0.0, 0.0, 0.0, 0.0, 0.0),
            p(50.0, 0.3, 0.3, 0.3, 0.0),
            p(90.0, 0.45, 0.8, 0.45, 0.15),
            p(140.0, 0.25, 0.4, 1.0, 0.25),
            p(190.0, 1.0, 0.2, 0.15, 0.35),
            p(240.0, 1.0, 0.9, 0.2, 0.5),
            p(255.0, 1.0, 0.9, 0.2, 0.5),
        ],
        // Dense tissue: only the brighter neuropil shows, faintly.
        "brain" => vec![
            p(0.0, 0.0, 0.0, 0.0, 0.0),
            p(BRAIN_CUT, 0.5, 0.2, 0.6, 0.0),
            p(BRAIN_CUT + 40.0, 0.9, 0.4, 0.5, 0.06),
            p(200.0, 1.0, 0.75, 0.4, 0.2),
            p(255.0, 1.0, 1.0, 0.85, 0.4),
        ],
        "peak" | "blackholes" => log_ramp(volume.range()),
        other => return Err(unknown(other)),
    };
    let entries = match volume.voxel_type() {
        super::volume::VoxelType::U8 => 256,
        _ => MAX_ENTRIES,
    };
    TransferFunction::from_points(&points, entries)
}

/// Where the brain colormap starts to show tissue (data units).
const BRAIN_CUT: f32 = 130.0;

/// The fraction of cells that are relevant under `tf` at `alpha_thres` (SPEC §3), by
/// brute force over every cell: a reference for tuning colormaps and for tests, not the
/// pyramid-based fast path.
pub fn relevant_fraction(volume: &Volume, tf: &TransferFunction, alpha_thres: f32) -> f64 {
    let mask = relevant_cells(volume, tf, alpha_thres);
    mask.iter().filter(|&&r| r).count() as f64 / mask.len().max(1) as f64
}

/// Relevance of every cell (x fastest, `cell_dims` of `volume`), by brute force over
/// each cell's 8 corners (SPEC §3).
pub fn relevant_cells(volume: &Volume, tf: &TransferFunction, alpha_thres: f32) -> Vec<bool> {
    let spacing = volume.spacing();
    let d = Vec3::from(spacing).length();
    let thr = tf.table_alpha_threshold(alpha_thres, d, tf.unit_distance(spacing));
    let test = |lo: f32, hi: f32| tf.max_alpha(lo, hi) > thr;
    match volume.data() {
        VoxelData::U8(v) => {
            // 8-bit ranges are few: tabulate the test once for every (min, max) pair.
            let table: Vec<bool> = (0..256 * 256)
                .map(|n| test((n >> 8) as f32, (n & 255) as f32))
                .collect();
            let rel = |lo: f32, hi: f32| table[((lo as usize) << 8) | hi as usize];
            cells_generic(volume.dims(), v, |x| x as f32, rel)
        }
        VoxelData::U16(v) => cells_generic(volume.dims(), v, |x| x as f32, test),
        VoxelData::F32(v) => cells_generic(volume.dims(), v, |x| x, test),
    }
}

fn cells_generic<T: Copy + Sync>(
    dims: [usize; 3],
    data: &[T],
    get: impl Fn(T) -> f32 + Sync,
    relevant: impl Fn(f32, f32) -> bool + Sync,
) -> Vec<bool> {
    let [nx, ny, _] = dims;
    let (cx, cy) = (nx - 1, ny - 1);
    let mut out = vec![false; cx * cy * (dims[2] - 1)];
    out.par_chunks_mut(cx * cy)
        .enumerate()
        .for_each(|(k, slab)| {
            // Min/max of the 4 samples in (j..j+1) × (k..k+1) per x, then pairs along x.
            let mut lo = vec![0f32; nx];
            let mut hi = vec![0f32; nx];
            for j in 0..cy {
                for i in 0..nx {
                    let s = [(0, 0), (1, 0), (0, 1), (1, 1)]
                        .map(|(dj, dk)| get(data[i + nx * ((j + dj) + ny * (k + dk))]));
                    lo[i] = s[0].min(s[1]).min(s[2]).min(s[3]);
                    hi[i] = s[0].max(s[1]).max(s[2]).max(s[3]);
                }
                for i in 0..cx {
                    slab[i + cx * j] = relevant(lo[i].min(lo[i + 1]), hi[i].max(hi[i + 1]));
                }
            }
        });
    out
}

fn unknown(name: &str) -> Error {
    Error::invalid(
        "dataset",
        format!(
            "`{name}` is not a built-in data set; expected one of {}",
            NAMES.join(", ")
        ),
    )
}

fn check_scale(scale: f32) -> Result<()> {
    if scale > 0.0 && scale <= 1.0 {
        Ok(())
    } else {
        Err(Error::invalid(
            "scale",
            format!("{scale}; expected 0 < scale <= 1 (1 is full size)"),
        ))
    }
}

/// Control points spaced logarithmically in value over a positive range: most samples
/// of `peak` and `blackholes` are small, so a linear ramp would hide all but the centres.
fn log_ramp((lo, hi): (f32, f32)) -> Vec<ControlPoint> {
    // Palette stops (t, rgb, alpha): dark blue → cyan → yellow → red → white.
    const STOPS: [(f32, [f32; 3], f32); 6] = [
        (0.0, [0.05, 0.05, 0.3], 0.0),
        (0.25, [0.1, 0.3, 0.9], 0.0008),
        (0.5, [0.1, 0.9, 0.9], 0.005),
        (0.7, [1.0, 0.9, 0.2], 0.04),
        (0.85, [1.0, 0.3, 0.1], 0.2),
        (1.0, [1.0, 1.0, 1.0], 0.7),
    ];
    let lo_pos = lo.max(hi * 1e-6).max(f32::MIN_POSITIVE);
    let ratio = (hi / lo_pos).max(1.0 + 1e-6);
    let mut points: Vec<ControlPoint> = STOPS
        .iter()
        .map(|&(t, [r, g, b], a)| ControlPoint {
            value: lo_pos * ratio.powf(t),
            rgba: [r, g, b, a],
        })
        .collect();
    // Anchor the table's domain at the true minimum.
    points[0].value = lo.min(points[0].value);
    points
}

// ---------------------------------------------------------------------------------------
// Randomness

/// splitmix64's finaliser: a good 64-bit mixer, used both as the stream RNG and as a
/// stateless per-voxel hash.
#[inline]
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in [0, 1) from a hash of `(key, n)`.
#[inline]
fn hash01(key: u64, n: u64) -> f32 {
    (mix(key ^ n.wrapping_mul(0x9E37_79B9_7F4A_7C15)) >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

/// splitmix64 stream.
struct Rng(u64);

impl Rng {
    fn new(seed: u64, stream: u64) -> Self {
        Rng(mix(seed ^ mix(stream.wrapping_add(0x5EED))))
    }
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.0)
    }
    /// Uniform in [0, 1).
    fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }
    /// Uniform integer in `lo..=hi`.
    fn int(&mut self, lo: u32, hi: u32) -> u32 {
        lo + (self.next_u64() % (hi - lo + 1) as u64) as u32
    }
    /// Standard normal (Box–Muller).
    fn normal(&mut self) -> f32 {
        let u = 1.0 - self.f32();
        let v = self.f32();
        (-2.0 * u.ln()).sqrt() * (TAU * v).cos()
    }
    fn unit(&mut self) -> Vec3 {
        Vec3::new(self.normal(), self.normal(), self.normal()).normalize_or(Vec3::X)
    }
    fn key(&mut self) -> u64 {
        self.next_u64()
    }
}

/// Value noise on a regular lattice over the normalised cube [0,1]³, smoothstep
/// interpolated, values in [-1, 1].
struct Lattice {
    n: [usize; 3],
    v: Vec<f32>,
}

impl Lattice {
    /// A lattice whose features are about `wavelength` full-size voxels across.
    fn new(rng: &mut Rng, full: [usize; 3], wavelength: f32) -> Self {
        let n = full.map(|d| (d as f32 / wavelength).ceil() as usize + 2);
        let v = (0..n[0] * n[1] * n[2])
            .map(|_| rng.f32() * 2.0 - 1.0)
            .collect();
        Lattice { n, v }
    }

    /// Lattice cell and smoothstep weight of normalised coordinate `u` on axis `a`.
    #[inline]
    fn locate(&self, a: usize, u: f32) -> (usize, f32) {
        let cells = (self.n[a] - 2) as f32;
        let x = (u * cells).clamp(0.0, cells);
        let i = (x as usize).min(self.n[a] - 2);
        let f = x - i as f32;
        (i, f * f * (3.0 - 2.0 * f))
    }

    /// The lattice collapsed along z at z-slice `k` of `grid`, from which the rows of
    /// that slice are interpolated ([`LatticeSlice::add_row`]). Separable: the lattice
    /// is collapsed along z once per slice and along y once per row, so a sample costs
    /// one lerp instead of a trilinear lookup, and a slice needs no full-size plane.
    fn slice(&self, grid: &Grid, k: usize) -> LatticeSlice<'_> {
        let [nx, _, nz] = grid.dims;
        let [lx, ly, _] = self.n;
        let (kz, wz) = self.locate(2, k as f32 / (nz - 1) as f32);
        let plane: Vec<f32> = (0..lx * ly)
            .map(|n| {
                let a = self.v[n + lx * ly * kz];
                a + wz * (self.v[n + lx * ly * (kz + 1)] - a)
            })
            .collect();
        let xs: Vec<(usize, f32)> = (0..nx)
            .map(|i| self.locate(0, i as f32 / (nx - 1) as f32))
            .collect();
        LatticeSlice {
            lattice: self,
            plane,
            xs,
            row: vec![0f32; lx],
        }
    }
}

/// One z-slice of a [`Lattice`]: the lattice plane at that z, the x weights and a row
/// of scratch.
struct LatticeSlice<'a> {
    lattice: &'a Lattice,
    plane: Vec<f32>,
    xs: Vec<(usize, f32)>,
    row: Vec<f32>,
}

impl LatticeSlice<'_> {
    /// Adds `amp ×` the noise at every sample of row `j` of this slice to `out` (`nx`
    /// values).
    fn add_row(&mut self, grid: &Grid, j: usize, amp: f32, out: &mut [f32]) {
        let ny = grid.dims[1];
        let lx = self.lattice.n[0];
        let (jy, wy) = self.lattice.locate(1, j as f32 / (ny - 1) as f32);
        for (x, r) in self.row.iter_mut().enumerate() {
            let a = self.plane[x + lx * jy];
            *r = a + wy * (self.plane[x + lx * (jy + 1)] - a);
        }
        for (o, &(ix, wx)) in out.iter_mut().zip(&self.xs) {
            let a = self.row[ix];
            *o += amp * (a + wx * (self.row[ix + 1] - a));
        }
    }
}

/// Fractal sum of lattices, each octave half the wavelength and half the amplitude;
/// roughly in [-1, 1].
struct Fbm(Vec<Lattice>);

impl Fbm {
    fn new(rng: &mut Rng, full: [usize; 3], wavelength: f32, octaves: u32) -> Self {
        Fbm((0..octaves)
            .map(|o| Lattice::new(rng, full, wavelength / (1 << o) as f32))
            .collect())
    }
    /// The octaves collapsed at z-slice `k` (see [`Lattice::slice`]).
    fn slice(&self, grid: &Grid, k: usize) -> FbmSlice<'_> {
        FbmSlice(self.0.iter().map(|l| l.slice(grid, k)).collect())
    }
}

/// One z-slice of an [`Fbm`].
struct FbmSlice<'a>(Vec<LatticeSlice<'a>>);

impl FbmSlice<'_> {
    /// Adds the fBm of row `j` of this slice to `out` (`nx` values), octave by octave.
    fn add_row(&mut self, grid: &Grid, j: usize, out: &mut [f32]) {
        let norm: f32 = (0..self.0.len()).map(|o| 0.5f32.powi(o as i32)).sum();
        for (o, l) in self.0.iter_mut().enumerate() {
            l.add_row(grid, j, 1.6 * 0.5f32.powi(o as i32) / norm, out);
        }
    }
}

// ---------------------------------------------------------------------------------------
// Sampling grid and rasterisation

/// The scaled sampling grid and its map into the full-size frame.
struct Grid {
    dims: [usize; 3],
    full: [usize; 3],
    /// Full-size voxels per scaled sample step, per axis.
    step: Vec3,
}

impl Grid {
    fn new(dims: [usize; 3], full: [usize; 3]) -> Self {
        let step = Vec3::from_array([0, 1, 2].map(|a| (full[a] - 1) as f32 / (dims[a] - 1) as f32));
        Grid { dims, full, step }
    }
    /// Extent of the full-size frame (voxel units).
    fn extent(&self) -> Vec3 {
        Vec3::from_array(self.full.map(|n| (n - 1) as f32))
    }
    /// The largest scaled voxel size in full-size units.
    fn voxel(&self) -> f32 {
        self.step.max_element()
    }
    fn len(&self) -> usize {
        self.dims.iter().product()
    }
    /// Inclusive sample-index range covering the full-frame box `lo..hi`, or None.
    fn index_box(&self, lo: Vec3, hi: Vec3) -> Option<[(usize, usize); 3]> {
        let mut r = [(0, 0); 3];
        for a in 0..3 {
            let i0 = (lo[a] / self.step[a]).ceil().max(0.0);
            let i1 = (hi[a] / self.step[a])
                .floor()
                .min((self.dims[a] - 1) as f32);
            if i0 > i1 {
                return None;
            }
            r[a] = (i0 as usize, i1 as usize);
        }
        Some(r)
    }
}

/// Reports finished z-slices through the caller's callback.
struct Progress<'a> {
    f: &'a (dyn Fn(u64, u64) + Sync),
    done: AtomicU64,
    total: u64,
}

impl<'a> Progress<'a> {
    fn new(f: &'a (dyn Fn(u64, u64) + Sync), total: u64) -> Self {
        f(0, total);
        Progress {
            f,
            done: AtomicU64::new(0),
            total,
        }
    }
    fn tick(&self) {
        let d = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        (self.f)(d.min(self.total), self.total);
    }
}

/// Fills the volume slice by slice in parallel: `f(k, slice)` writes z-slice `k`.
fn fill<T: Copy + Default + Send>(
    grid: &Grid,
    prog: &Progress,
    f: impl Fn(usize, &mut [T]) + Sync,
) -> Vec<T> {
    let mut data = vec![T::default(); grid.len()];
    data.par_chunks_mut(grid.dims[0] * grid.dims[1])
        .enumerate()
        .for_each(|(k, slice)| {
            f(k, slice);
            prog.tick();
        });
    data
}

/// A primitive in the full-size frame with a peak value and an anti-aliased edge.
#[derive(Clone, Copy, Debug)]
enum Shape {
    /// A tapered tube from `a` (radius `ra`, value `va`) to `b` (`rb`, `vb`) with round caps.
    Capsule {
        a: Vec3,
        b: Vec3,
        ra: f32,
        rb: f32,
        va: f32,
        vb: f32,
    },
    Ball {
        c: Vec3,
        r: f32,
        v: f32,
    },
}

impl Shape {
    /// Full-frame box outside which the shape is zero, for edge width `w`.
    fn bounds(&self, w: f32) -> (Vec3, Vec3) {
        match *self {
            Shape::Capsule { a, b, ra, rb, .. } => {
                let r = ra.max(rb) + 0.5 * w;
                (a.min(b) - r, a.max(b) + r)
            }
            Shape::Ball { c, r, .. } => (c - (r + 0.5 * w), c + (r + 0.5 * w)),
        }
    }

    #[inline]
    fn value(&self, p: Vec3, w: f32) -> f32 {
        // Linear coverage ramp of width w centred on the surface.
        let cov = |d: f32, r: f32| ((r - d) / w + 0.5).clamp(0.0, 1.0);
        match *self {
            Shape::Capsule {
                a,
                b,
                ra,
                rb,
                va,
                vb,
            } => {
                let ab = b - a;
                let l2 = ab.length_squared();
                let t = if l2 > 0.0 {
                    ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let d = (p - (a + ab * t)).length();
                (va + t * (vb - va)) * cov(d, ra + t * (rb - ra))
            }
            Shape::Ball { c, r, v } => v * cov((p - c).length(), r),
        }
    }
}

/// Rasterises `shapes` into `data` with `max`, each shape only inside its bounding box;
/// parallel over z-slices (each slice visits the shapes whose box meets it).
fn rasterize(data: &mut [u8], grid: &Grid, shapes: &[Shape], w: f32, prog: &Progress) {
    let [nx, ny, nz] = grid.dims;
    // Each shape's sample box once, and per block of `BLOCK` z-slices the shapes that
    // reach it: a list per slice of boxes would take 40 bytes per shape and slice (4×
    // the samples for vessels at scale 0.25).
    const BLOCK: usize = 16;
    let boxes: Vec<Option<[(u32, u32); 3]>> = shapes
        .iter()
        .map(|s| {
            let (lo, hi) = s.bounds(w);
            grid.index_box(lo, hi)
                .map(|b| b.map(|(a, z)| (a as u32, z as u32)))
        })
        .collect();
    let mut blocks: Vec<Vec<u32>> = vec![Vec::new(); nz.div_ceil(BLOCK)];
    for (n, b) in boxes.iter().enumerate() {
        if let Some([_, _, (k0, k1)]) = b {
            for block in &mut blocks[*k0 as usize / BLOCK..=*k1 as usize / BLOCK] {
                block.push(n as u32);
            }
        }
    }
    let step = grid.step;
    data.par_chunks_mut(nx * ny)
        .enumerate()
        .for_each(|(k, slice)| {
            let z = k as f32 * step.z;
            for &n in &blocks[k / BLOCK] {
                let Some([(i0, i1), (j0, j1), (k0, k1)]) = boxes[n as usize] else {
                    continue;
                };
                if (k as u32) < k0 || (k as u32) > k1 {
                    continue;
                }
                let (i0, i1) = (i0 as usize, i1 as usize);
                let s = &shapes[n as usize];
                for j in j0 as usize..=j1 as usize {
                    let y = j as f32 * step.y;
                    let row = &mut slice[j * nx..(j + 1) * nx];
                    for (i, out) in row.iter_mut().enumerate().take(i1 + 1).skip(i0) {
                        let v = s.value(Vec3::new(i as f32 * step.x, y, z), w);
                        let q = (v + 0.5).min(255.0) as u8;
                        *out = (*out).max(q);
                    }
                }
            }
            prog.tick();
        });
}

/// Rotates `dir` by `angle` about a random axis perpendicular to it.
fn turn(rng: &mut Rng, dir: Vec3, angle: f32) -> Vec3 {
    let axis = dir
        .cross(rng.unit())
        .normalize_or(dir.any_orthonormal_vector());
    (Quat::from_axis_angle(axis, angle) * dir).normalize()
}

// ---------------------------------------------------------------------------------------
// neurons

/// One growing neurite.
struct Branch {
    pos: Vec3,
    dir: Vec3,
    radius: f32,
    value: f32,
    generation: u32,
    length: f32,
}

fn neurons(grid: &Grid, seed: u64, progress: &(dyn Fn(u64, u64) + Sync)) -> Vec<u8> {
    let mut rng = Rng::new(seed, 1);
    let ext = grid.extent();
    let mut shapes = Vec::new();
    let cells = 5;
    for _ in 0..cells {
        let soma = Vec3::new(
            rng.range(0.15, 0.85) * ext.x,
            rng.range(0.15, 0.85) * ext.y,
            rng.range(0.35, 0.65) * ext.z,
        );
        let soma_r = rng.range(5.0, 7.5);
        shapes.push(Shape::Ball {
            c: soma,
            r: soma_r,
            v: 235.0,
        });
        let primaries = rng.int(3, 5);
        let phase = rng.range(0.0, TAU);
        let mut stack = Vec::new();
        for p in 0..primaries {
            let ang = phase + (p as f32 + rng.range(-0.3, 0.3)) * TAU / primaries as f32;
            let dir = Vec3::new(ang.cos(), ang.sin(), rng.range(-0.2, 0.2)).normalize();
            stack.push(Branch {
                pos: soma + dir * soma_r * 0.7,
                dir,
                radius: rng.range(1.8, 2.3),
                value: rng.range(170.0, 220.0),
                generation: 0,
                length: rng.range(160.0, 300.0),
            });
        }
        while let Some(b) = stack.pop() {
            grow_neurite(&mut rng, b, ext, &mut shapes, &mut stack);
        }
    }

    let w = 1.5f32.max(1.5 * grid.voxel());
    let prog = Progress::new(progress, 2 * grid.dims[2] as u64);
    // Faint noise floor (≤ 24): slow background glow plus per-voxel shot noise.
    let mut data = noise_floor(&mut rng, grid, &prog, 120.0, [8.0, 6.0, 10.0]);
    rasterize(&mut data, grid, &shapes, w, &prog);
    data
}

/// A background of `base + glow·lattice(wavelength) + white·uniform` (`[base, glow,
/// white]`), the lattice smooth and the white part per voxel.
fn noise_floor(
    rng: &mut Rng,
    grid: &Grid,
    prog: &Progress,
    wavelength: f32,
    [base, glow, white]: [f32; 3],
) -> Vec<u8> {
    let lattice = Lattice::new(rng, grid.full, wavelength);
    let key = rng.key();
    let [nx, ny, _] = grid.dims;
    fill(grid, prog, |k, slice: &mut [u8]| {
        // Row by row: a full-size f32 plane per worker would add to the peak memory.
        let mut lk = lattice.slice(grid, k);
        let mut smooth = vec![base; nx];
        for (j, out) in slice.chunks_exact_mut(nx).enumerate().take(ny) {
            smooth.fill(base);
            lk.add_row(grid, j, glow, &mut smooth);
            let first = (nx * ny * k + nx * j) as u64;
            for (i, (o, s)) in out.iter_mut().zip(&smooth).enumerate() {
                *o = (s + white * hash01(key, first + i as u64)).clamp(0.0, 255.0) as u8;
            }
        }
    })
}

/// A random walk with smooth curvature: the direction turns by an angular velocity that
/// itself drifts slowly, so paths bend gently instead of jittering.
fn grow_neurite(
    rng: &mut Rng,
    b: Branch,
    ext: Vec3,
    shapes: &mut Vec<Shape>,
    stack: &mut Vec<Branch>,
) {
    const STEP: f32 = 3.0;
    let (mut pos, mut dir, mut r, mut v) = (b.pos, b.dir, b.radius, b.value);
    let mut omega = Vec3::ZERO;
    let mut travelled = 0.0;
    while travelled < b.length {
        omega = omega * 0.85 + rng.unit() * 0.035;
        dir = (dir + omega.cross(dir)).normalize();
        // Trees spread mostly within the (thin) optical section; bounce off its faces.
        dir.z *= 0.97;
        if (pos.z < 10.0 && dir.z < 0.0) || (pos.z > ext.z - 10.0 && dir.z > 0.0) {
            dir.z = -dir.z;
        }
        dir = dir.normalize();
        let next = pos + dir * STEP;
        let r_next = (r * 0.996).max(0.8);
        let v_next = (v + rng.range(-6.0, 6.0)).clamp(110.0, 230.0);
        shapes.push(Shape::Capsule {
            a: pos,
            b: next,
            ra: r,
            rb: r_next,
            va: v,
            vb: v_next,
        });
        (pos, r, v) = (next, r_next, v_next);
        travelled += STEP;
        if pos.x < 0.0 || pos.y < 0.0 || pos.x > ext.x || pos.y > ext.y {
            break; // left the field of view
        }
        // Varicosities (boutons) on thin branches.
        if r < 1.4 && rng.f32() < 0.03 {
            shapes.push(Shape::Ball {
                c: pos,
                r: r * 1.9,
                v: (v + 20.0).min(240.0),
            });
        }
        if b.generation < 4 && rng.f32() < 0.027 {
            let angle = rng.range(0.45, 1.0);
            stack.push(Branch {
                pos,
                dir: turn(rng, dir, angle),
                radius: (r * 0.8).max(0.8),
                value: v * 0.92,
                generation: b.generation + 1,
                length: (b.length - travelled).max(40.0) * rng.range(0.5, 0.9),
            });
        }
    }
}

// ---------------------------------------------------------------------------------------
// vessels

struct Vessel {
    pos: Vec3,
    dir: Vec3,
    radius: f32,
}

fn vessels(grid: &Grid, seed: u64, progress: &(dyn Fn(u64, u64) + Sync)) -> Vec<u8> {
    let mut rng = Rng::new(seed, 2);
    let ext = grid.extent();
    let mut shapes = Vec::new();
    // Three trunks entering from different faces.
    let roots = [
        Vessel {
            pos: Vec3::new(0.5 * ext.x, 0.45 * ext.y, 0.0),
            dir: Vec3::new(0.1, 0.05, 1.0).normalize(),
            radius: 16.0,
        },
        Vessel {
            pos: Vec3::new(0.0, 0.6 * ext.y, 0.55 * ext.z),
            dir: Vec3::new(1.0, -0.1, 0.1).normalize(),
            radius: 13.0,
        },
        Vessel {
            pos: Vec3::new(0.35 * ext.x, ext.y, 0.35 * ext.z),
            dir: Vec3::new(0.1, -1.0, 0.2).normalize(),
            radius: 12.0,
        },
    ];
    let mut stack: Vec<Vessel> = roots.into_iter().collect();
    while let Some(b) = stack.pop() {
        grow_vessel(&mut rng, b, ext, &mut shapes, &mut stack);
    }

    let w = 1.5f32.max(1.5 * grid.voxel());
    let prog = Progress::new(progress, 2 * grid.dims[2] as u64);
    let mut data = noise_floor(&mut rng, grid, &prog, 90.0, [10.0, 8.0, 12.0]);
    rasterize(&mut data, grid, &shapes, w, &prog);
    data
}

/// One vessel segment of length ∝ radius, then a Murray's-law bifurcation
/// (r³ = r₁³ + r₂³) with the thinner child deviating more.
fn grow_vessel(
    rng: &mut Rng,
    b: Vessel,
    ext: Vec3,
    shapes: &mut Vec<Shape>,
    stack: &mut Vec<Vessel>,
) {
    const MIN_RADIUS: f32 = 0.8;
    let length = b.radius * rng.range(7.0, 12.0) + 14.0;
    let step = (0.6 * b.radius).clamp(1.5, 6.0);
    let (mut pos, mut dir, r) = (b.pos, b.dir, b.radius);
    // Thick vessels are bright (more contrast agent per voxel), capillaries dimmer.
    let v = 150.0 + 80.0 * (r / 8.0).min(1.0);
    let mut omega = Vec3::ZERO;
    let mut travelled = 0.0;
    let mut rr = r;
    while travelled < length {
        omega = omega * 0.8 + rng.unit() * (0.03 + 0.05 / r.max(1.0));
        dir = (dir + omega.cross(dir)).normalize();
        // Organs are bounded: thin vessels bounce off the faces (thick trunks may
        // leave, as real ones do).
        if r < 6.0 {
            for a in 0..3 {
                let margin = 4.0 * r + 8.0;
                if (pos[a] < margin && dir[a] < 0.0) || (pos[a] > ext[a] - margin && dir[a] > 0.0) {
                    dir[a] = -dir[a];
                }
            }
            dir = dir.normalize();
        }
        let next = pos + dir * step;
        let r_next = rr * 0.997;
        shapes.push(Shape::Capsule {
            a: pos,
            b: next,
            ra: rr,
            rb: r_next,
            va: v,
            vb: v,
        });
        pos = next;
        rr = r_next;
        travelled += step;
        if pos.cmplt(Vec3::ZERO).any() || pos.cmpgt(ext).any() {
            return; // left the volume: no children
        }
    }
    if rr < MIN_RADIUS {
        return;
    }
    let r1 = rr * rng.range(0.72, 0.88);
    let r2 = (rr.powi(3) - r1.powi(3)).max(0.0).cbrt();
    let axis = dir
        .cross(rng.unit())
        .normalize_or(dir.any_orthonormal_vector());
    for (radius, angle) in [(r1, rng.range(0.15, 0.45)), (r2, -rng.range(0.5, 0.95))] {
        if radius >= MIN_RADIUS {
            stack.push(Vessel {
                pos,
                dir: (Quat::from_axis_angle(axis, angle) * dir).normalize(),
                radius,
            });
        }
    }
}

// ---------------------------------------------------------------------------------------
// molecule

fn molecule(grid: &Grid, seed: u64, progress: &(dyn Fn(u64, u64) + Sync)) -> Vec<u8> {
    let mut rng = Rng::new(seed, 3);
    let ext = grid.extent();
    // (value, radius in voxels): C, N, O, S with their relative abundance.
    const ATOMS: [(f32, f32, f32); 4] = [
        (90.0, 6.0, 0.55),
        (140.0, 5.6, 0.17),
        (190.0, 5.4, 0.22),
        (240.0, 6.6, 0.06),
    ];
    let mut shapes = Vec::new();
    let clusters = 15;
    for _ in 0..clusters {
        let centre = Vec3::new(
            rng.range(0.25, 0.75) * ext.x,
            rng.range(0.25, 0.75) * ext.y,
            rng.range(0.25, 0.75) * ext.z,
        );
        let radius = rng.range(24.0, 38.0);
        // A folded chain (a protein-like backbone) kept inside the cluster's ball.
        let atoms = (radius * radius * radius / 180.0) as u32;
        let (mut pos, mut dir) = (centre, rng.unit());
        for _ in 0..atoms {
            let mut x = rng.f32();
            let (value, r, _) = *ATOMS
                .iter()
                .find(|a| {
                    x -= a.2;
                    x < 0.0
                })
                .unwrap_or(&ATOMS[0]);
            shapes.push(Shape::Ball {
                c: pos,
                r,
                v: value,
            });
            dir = (dir + rng.unit() * 0.9).normalize();
            let out = pos - centre;
            if out.length() > radius {
                dir = (dir - out.normalize() * 1.2).normalize();
            }
            pos += dir * 5.0;
        }
    }
    let w = 1.0f32.max(grid.voxel());
    let prog = Progress::new(progress, grid.dims[2] as u64);
    let mut data = vec![0u8; grid.len()];
    rasterize(&mut data, grid, &shapes, w, &prog);
    data
}

// ---------------------------------------------------------------------------------------
// brain

fn brain(grid: &Grid, seed: u64, progress: &(dyn Fn(u64, u64) + Sync)) -> Vec<u8> {
    let mut rng = Rng::new(seed, 4);
    let warp = [0, 1, 2].map(|_| Lattice::new(&mut rng, grid.full, 150.0));
    let tissue = Fbm::new(&mut rng, grid.full, 64.0, 4);
    let key = rng.key();
    // Central brain and the two optic lobes, in normalised coordinates (centre, radii).
    let lobes = [
        (Vec3::new(0.5, 0.55, 0.5), Vec3::new(0.24, 0.36, 0.5)),
        (Vec3::new(0.19, 0.5, 0.5), Vec3::new(0.17, 0.42, 0.47)),
        (Vec3::new(0.81, 0.5, 0.5), Vec3::new(0.17, 0.42, 0.47)),
    ];
    let prog = Progress::new(progress, grid.dims[2] as u64);
    let [nx, ny, nz] = grid.dims;
    fill(grid, &prog, |k, slice: &mut [u8]| {
        // Row by row: full-size f32 planes per worker would add to the peak memory.
        let mut warp_k = warp.each_ref().map(|l| l.slice(grid, k));
        let mut tissue_k = tissue.slice(grid, k);
        let row = || vec![0f32; nx];
        let mut warped = [row(), row(), row()];
        let mut tissue_row = row();
        let first = (nx * ny * k) as u64;
        let w = k as f32 / (nz - 1) as f32;
        for j in 0..ny {
            for (buf, l) in warped.iter_mut().zip(&mut warp_k) {
                buf.fill(0.0);
                l.add_row(grid, j, 0.05, buf);
            }
            tissue_row.fill(0.0);
            tissue_k.add_row(grid, j, &mut tissue_row);
            let v_ = j as f32 / (ny - 1) as f32;
            for i in 0..nx {
                let n = i + nx * j;
                let u = Vec3::new(i as f32 / (nx - 1) as f32, v_, w);
                let q = u + Vec3::new(warped[0][i], warped[1][i], warped[2][i]);
                // Ellipsoid "radius" m < 1 inside; the union is the min.
                let m = lobes
                    .iter()
                    .map(|&(c, r)| ((q - c) / r).length_squared())
                    .fold(f32::INFINITY, f32::min)
                    .sqrt();
                let mut v = 6.0 + 10.0 * hash01(key, first + n as u64);
                if m < 1.02 {
                    let edge = ((1.02 - m) / 0.06).clamp(0.0, 1.0);
                    let t = tissue_row[i];
                    // Folds: layers parallel to the surface, bent by the tissue noise.
                    let folds = 0.5 + 0.5 * (TAU * (m * 5.0 + 0.7 * t)).sin();
                    let level = (0.55 * (0.5 + 0.5 * t) + 0.45 * folds).clamp(0.0, 1.0);
                    v += edge * (30.0 + 200.0 * level);
                }
                slice[n] = v.min(255.0) as u8;
            }
        }
    })
}

// ---------------------------------------------------------------------------------------
// peak and blackholes

/// Sample index → coordinate in [−1, 1].
#[inline]
fn signed(i: usize, n: usize) -> f32 {
    -1.0 + 2.0 * i as f32 / (n - 1) as f32
}

fn peak(grid: &Grid, progress: &(dyn Fn(u64, u64) + Sync)) -> Vec<f32> {
    let prog = Progress::new(progress, grid.dims[2] as u64);
    let [nx, ny, nz] = grid.dims;
    fill(grid, &prog, |k, slice: &mut [f32]| {
        let z = signed(k, nz);
        for j in 0..ny {
            let y = signed(j, ny);
            for i in 0..nx {
                let x = signed(i, nx);
                slice[i + nx * j] = 1.0 / (x * x + y * y + z * z + 1e-3);
            }
        }
    })
}

fn blackholes(grid: &Grid, seed: u64, progress: &(dyn Fn(u64, u64) + Sync)) -> Vec<f32> {
    let mut rng = Rng::new(seed, 6);
    const HOLES: usize = 7;
    const EPS: f32 = 0.02;
    // Per hole: position, mass, angular frequency (rad per unit of [−1,1]), phase.
    let holes: Vec<(Vec3, f32, f32, f32)> = (0..HOLES)
        .map(|_| {
            let p = Vec3::new(
                rng.range(-0.7, 0.7),
                rng.range(-0.7, 0.7),
                rng.range(-0.7, 0.7),
            );
            (
                p,
                rng.range(0.3, 1.0),
                rng.range(50.0, 110.0),
                rng.range(0.0, TAU),
            )
        })
        .collect();
    let prog = Progress::new(progress, grid.dims[2] as u64);
    let [nx, ny, nz] = grid.dims;
    let xs: Vec<f32> = (0..nx).map(|i| signed(i, nx)).collect();
    fill(grid, &prog, |k, slice: &mut [f32]| {
        let z = signed(k, nz);
        for (j, row) in slice.chunks_exact_mut(nx).enumerate() {
            let y = signed(j, ny);
            // Hole by hole over a whole row: a branch-free loop the compiler vectorises.
            for &(p, m, w, phase) in &holes {
                let dyz = (y - p.y) * (y - p.y) + (z - p.z) * (z - p.z);
                for (f, &x) in row.iter_mut().zip(&xs) {
                    let d = ((x - p.x) * (x - p.x) + dyz).sqrt();
                    *f += m / (d + EPS) * (1.0 + 0.5 * fast_sin(w * d + phase));
                }
            }
        }
    })
}

/// sin(x) to ~4e-6 absolute, several times faster than `f32::sin` for the large
/// arguments of `blackholes`: reduce to [−π/2, π/2], then an odd Taylor polynomial.
#[inline]
fn fast_sin(x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    // Round to nearest by adding and removing 1.5·2²³ (|x/2π| < 2²²): plain float
    // adds, where `round` is a libm call without SSE4.1 and `as i32` does not
    // vectorise. The selects below keep loops over it branch-free.
    const MAGIC: f32 = 12_582_912.0;
    let mut y = x - TAU * ((x * (1.0 / TAU) + MAGIC) - MAGIC);
    y = if y > FRAC_PI_2 { PI - y } else { y };
    y = if y < -FRAC_PI_2 { -PI - y } else { y };
    let y2 = y * y;
    y * (1.0
        + y2 * (-1.0 / 6.0 + y2 * (1.0 / 120.0 + y2 * (-1.0 / 5040.0 + y2 * (1.0 / 362_880.0)))))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gen_at(name: &str, scale: f32, seed: u64) -> Volume {
        generate(name, scale, seed, &|_, _| {}).unwrap()
    }

    fn bytes(v: &Volume) -> Vec<u8> {
        match v.data() {
            VoxelData::U8(d) => d.clone(),
            VoxelData::U16(d) => d.iter().flat_map(|x| x.to_le_bytes()).collect(),
            VoxelData::F32(d) => d.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    #[test]
    fn deterministic_per_seed() {
        for name in NAMES {
            let a = gen_at(name, 0.1, 7);
            let b = gen_at(name, 0.1, 7);
            assert_eq!(bytes(&a), bytes(&b), "{name}: same seed, different bytes");
            if *name != "peak" {
                let c = gen_at(name, 0.1, 8);
                assert_ne!(bytes(&a), bytes(&c), "{name}: seed is ignored");
            }
        }
    }

    #[test]
    fn same_bytes_on_one_thread() {
        // The parallel fill and rasteriser must not depend on scheduling.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        for name in ["neurons", "vessels", "brain", "blackholes"] {
            let par = gen_at(name, 0.15, 5);
            let one = pool.install(|| gen_at(name, 0.15, 5));
            assert_eq!(bytes(&par), bytes(&one), "{name}");
        }
    }

    #[test]
    fn dims_follow_scale() {
        assert_eq!(dims_at("neurons", 1.0).unwrap(), [654, 993, 200]);
        assert_eq!(dims_at("neurons", 0.5).unwrap(), [327, 497, 100]);
        assert_eq!(dims_at("brain", 0.01).unwrap(), [8, 8, 8]);
        let v = gen_at("molecule", 0.2, 1);
        assert_eq!(v.dims(), [37, 40, 31]);
        assert_eq!(v.spacing(), [1.0; 3]);
        let v = gen_at("peak", 0.125, 1);
        assert_eq!(v.dims(), [32, 32, 32]);
    }

    #[test]
    fn scaled_volume_is_a_small_version_of_the_full_one() {
        // Geometry lives in the full-size frame: a half-scale sample sees what the
        // nearest full-size sample sees, except near edges (wider anti-aliasing).
        for name in ["molecule", "neurons"] {
            let full = gen_at(name, 1.0, 2);
            let half = gen_at(name, 0.5, 2);
            let [fx, fy, fz] = full.dims();
            let [hx, hy, hz] = half.dims();
            let near = |i: usize, h: usize, f: usize| {
                (i as f32 * (f - 1) as f32 / (h - 1) as f32).round() as usize
            };
            let (mut both, mut either) = (0usize, 0usize);
            for k in 0..hz {
                for j in 0..hy {
                    for i in 0..hx {
                        let a = half.value(i, j, k) > 60.0;
                        let b =
                            full.value(near(i, hx, fx), near(j, hy, fy), near(k, hz, fz)) > 60.0;
                        both += (a && b) as usize;
                        either += (a || b) as usize;
                    }
                }
            }
            let iou = both as f64 / either.max(1) as f64;
            let want = if name == "molecule" { 0.9 } else { 0.55 };
            assert!(iou > want, "{name}: bright-region overlap {iou:.3}");
        }
    }

    #[test]
    fn bad_name_and_scale_are_errors() {
        let e = generate("nerons", 0.1, 1, &|_, _| {})
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("dataset") && e.contains("neurons, vessels"),
            "{e}"
        );
        for s in [0.0, -0.5, 1.5, f32::NAN] {
            let e = generate("neurons", s, 1, &|_, _| {})
                .unwrap_err()
                .to_string();
            assert!(e.contains("scale"), "{s}: {e}");
        }
        let v = gen_at("peak", 0.1, 1);
        assert!(default_colormap("nope", &v).is_err());
    }

    #[test]
    fn progress_reaches_total() {
        use std::sync::Mutex;
        let last = Mutex::new((0, 0));
        generate("vessels", 0.1, 1, &|d, t| {
            let mut l = last.lock().unwrap();
            l.0 = l.0.max(d);
            l.1 = t;
        })
        .unwrap();
        let (d, t) = *last.lock().unwrap();
        assert!(t > 0 && d == t, "{d}/{t}");
    }

    #[test]
    fn fast_sin_is_close() {
        for n in 0..10_000 {
            let x = -400.0 + 0.08 * n as f32;
            assert!((fast_sin(x) - x.sin()).abs() < 2e-4, "{x}");
        }
    }

    #[test]
    fn peak_matches_formula() {
        let v = gen_at("peak", 0.125, 1);
        let n = 32;
        let c = |i: usize| -1.0 + 2.0 * i as f32 / (n - 1) as f32;
        for (i, j, k) in [(0, 0, 0), (15, 16, 3), (31, 5, 16)] {
            let want = 1.0 / (c(i).powi(2) + c(j).powi(2) + c(k).powi(2) + 1e-3);
            assert!((v.value(i, j, k) - want).abs() <= 1e-5 * want);
        }
    }

    /// Relevant fraction at `scale` under the default colormap.
    fn fraction(name: &str, scale: f32) -> f64 {
        let v = gen_at(name, scale, 1);
        let tf = default_colormap(name, &v).unwrap();
        relevant_fraction(&v, &tf, 0.03)
    }

    #[test]
    fn relevant_fractions_near_targets_at_small_scale() {
        // Full-size targets (SPEC §10) and measured full-size fractions: neurons 0.15 %,
        // vessels 1.1 %, molecule 14 %, brain 23.5 %. A coarser grid dilates every
        // structure by up to one (coarse) cell, so the fractions grow as the scale
        // shrinks; the bands are for the scales tested, about ±40 % around what they
        // measure there, tight enough to catch a visible noise floor or lost geometry.
        let bands = [
            ("neurons", 0.25, 0.004, 0.012),
            ("neurons", 0.5, 0.0018, 0.0045),
            ("vessels", 0.25, 0.02, 0.055),
            ("molecule", 0.25, 0.13, 0.25),
            ("molecule", 0.5, 0.12, 0.19),
            ("brain", 0.25, 0.25, 0.40),
            ("brain", 0.5, 0.22, 0.32),
        ];
        for (name, scale, lo, hi) in bands {
            let f = fraction(name, scale);
            assert!(
                (lo..=hi).contains(&f),
                "{name}@{scale}: {f:.5} not in {lo}..{hi}"
            );
        }
    }

    #[test]
    fn noise_floor_is_hidden_by_default_colormap() {
        let v = gen_at("neurons", 0.2, 1);
        let tf = default_colormap("neurons", &v).unwrap();
        assert_eq!(tf.max_alpha(0.0, 25.0), 0.0);
        let VoxelData::U8(d) = v.data() else { panic!() };
        // Mostly floor, but with some bright neurite samples.
        let floor = d.iter().filter(|&&x| x <= 25).count() as f64 / d.len() as f64;
        assert!(floor > 0.98, "{floor}");
        assert!(d.iter().any(|&x| x > 150));
    }

    /// Sizes of the 6-connected components of relevant cells, largest first.
    fn components(v: &Volume, mask: &[bool]) -> Vec<usize> {
        let [cx, cy, cz] = v.cell_dims();
        let mut seen = vec![false; mask.len()];
        let mut sizes = Vec::new();
        let mut stack = Vec::new();
        for start in 0..mask.len() {
            if !mask[start] || seen[start] {
                continue;
            }
            seen[start] = true;
            stack.push(start);
            let mut size = 0;
            while let Some(n) = stack.pop() {
                size += 1;
                let (i, j, k) = (n % cx, (n / cx) % cy, n / (cx * cy));
                let mut visit = |m: usize| {
                    if mask[m] && !seen[m] {
                        seen[m] = true;
                        stack.push(m);
                    }
                };
                if i > 0 {
                    visit(n - 1)
                }
                if i + 1 < cx {
                    visit(n + 1)
                }
                if j > 0 {
                    visit(n - cx)
                }
                if j + 1 < cy {
                    visit(n + cx)
                }
                if k > 0 {
                    visit(n - cx * cy)
                }
                if k + 1 < cz {
                    visit(n + cx * cy)
                }
            }
            sizes.push(size);
        }
        sizes.sort_unstable_by(|a, b| b.cmp(a));
        sizes
    }

    #[test]
    fn neurons_are_connected_trees_not_dots() {
        for scale in [0.25, 0.5] {
            let v = gen_at("neurons", scale, 3);
            let tf = default_colormap("neurons", &v).unwrap();
            let mask = relevant_cells(&v, &tf, 0.03);
            let sizes = components(&v, &mask);
            let total: usize = sizes.iter().sum();
            let top: usize = sizes.iter().take(12).sum();
            assert!(total > 1000, "{scale}: only {total} relevant cells");
            assert!(
                top as f64 >= 0.95 * total as f64,
                "{scale}: the 12 largest of {} components hold {top} of {total} cells",
                sizes.len()
            );
            // A handful of trees (somata whose arbours touch merge), not a dust of dots.
            assert!(sizes.len() <= 40, "{scale}: {} components", sizes.len());
            // Elongated: the largest component spans far more than a soma.
            assert!(
                sizes[0] > 2000,
                "{scale}: {:?}",
                &sizes[..sizes.len().min(5)]
            );
        }
    }
}
