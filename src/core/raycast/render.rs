//! The image loop: one ray per pixel through the camera of the GPU path, clipped to the
//! volume's bounds, integrated in either mode, parallel over 16×16 tiles with rayon.
//!
//! Rays are cast in world space and marched in voxel space: the ray `o + t·d` (world,
//! `|d| = 1`) maps through the inverse affine to `A⁻¹o + t·L⁻¹d`, with the same `t`,
//! so every step length and the integral stay in world units. For a spacing diagonal
//! this is the wave-1 arithmetic (`o / s`, `d / s`, clipped to the world box).

use std::time::Instant;

use glam::{DMat4, Vec3};
use rayon::prelude::*;

use super::field::{Field, Integrand, MultiField};
use super::integrate::{self, AdaptiveParams, Integral, StandardParams, Workspace};
use super::skip::Occupancy;
use crate::core::blend::Blend;
use crate::core::camera::Camera;
use crate::core::error::{Error, Result};
use crate::core::shade::{NormalMatrix, Shading, normal_from_affine};
use crate::core::transfer::TransferFunction;
use crate::core::volume::{Volume, VoxelData};

/// Tile edge in pixels.
const TILE: u32 = 16;

/// Step of [`reference_image`] in voxels.
pub const REFERENCE_STEP: f32 = 0.1;

/// Smallest step (standard) and initial interval (adaptive), in voxels.
pub const MIN_STEP: f32 = 0.01;
/// Largest step, in voxels (a ray then takes one step per span).
pub const MAX_STEP: f32 = 1e6;
/// Most bisections of an initial interval (2^-24 of an interval is below f32
/// resolution along any ray).
pub const MAX_DEPTH: u8 = 24;

/// How rays are integrated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Uniform steps, trapezoid rule, early ray termination.
    Standard,
    /// Error-controlled adaptive bisection (SPEC §9).
    Adaptive,
}

impl Mode {
    /// Parses `standard` or `adaptive`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "standard" => Ok(Mode::Standard),
            "adaptive" => Ok(Mode::Adaptive),
            other => Err(Error::invalid(
                "mode",
                format!("`{other}` is not one of standard, adaptive"),
            )),
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Mode::Standard => "standard",
            Mode::Adaptive => "adaptive",
        })
    }
}

/// Parameters of a rendering. Lengths are in voxels: units of the smallest spacing.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RenderOptions {
    /// Integration mode.
    pub mode: Mode,
    /// Standard mode: step length.
    pub step: f32,
    /// Adaptive mode: interval length of the initial discretisation.
    pub initial_step: f32,
    /// Adaptive mode: relative tolerance of the global error.
    pub ctol: f64,
    /// Early ray termination below this accumulated transparency (0: off).
    pub min_transparency: f64,
    /// Adaptive mode: most bisections of an initial interval.
    pub max_depth: u8,
    /// Adaptive mode: most intervals per ray.
    pub max_intervals: usize,
    /// Background colour composited behind the remaining transparency.
    pub background: [f32; 3],
    /// Composite (the integral above), or a projection: MIP / minIP take the largest /
    /// smallest value sampled every `step` voxels (standard mode's step; both modes)
    /// and show `rgb·α` of it over the background (SPEC §12).
    pub blend: Blend,
    /// Composite only: headlight shading of each sample's colour from the gradient
    /// ([`crate::core::shade`]; the GPU's `--shade`).
    pub shade: Option<Shading>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            mode: Mode::Standard,
            step: 0.5,
            initial_step: 4.0,
            ctol: 1e-2,
            min_transparency: 1e-2,
            max_depth: 12,
            max_intervals: 1 << 14,
            background: [0.0; 3],
            blend: Blend::Composite,
            shade: None,
        }
    }
}

impl RenderOptions {
    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<()> {
        let pos = |name: &str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(Error::invalid(name, format!("{x}; must be finite and > 0")))
            }
        };
        pos("step", self.step as f64)?;
        pos("initial step", self.initial_step as f64)?;
        pos("ctol", self.ctol)?;
        // Steps are in voxels: below MIN_STEP a ray of a 1000-voxel diagonal takes
        // 10^5 steps and an image minutes; a smaller step only repeats samples.
        for (name, x) in [("step", self.step), ("initial step", self.initial_step)] {
            if !(MIN_STEP..=MAX_STEP).contains(&x) {
                return Err(Error::invalid(
                    name,
                    format!("{x} voxels; must lie in {MIN_STEP}..={MAX_STEP} voxels"),
                ));
            }
        }
        if self.max_depth > MAX_DEPTH {
            return Err(Error::invalid(
                "max depth",
                format!("{}; must be at most {MAX_DEPTH}", self.max_depth),
            ));
        }
        if !(0.0..1.0).contains(&self.min_transparency) {
            return Err(Error::invalid(
                "early termination threshold",
                format!("{}; must lie in [0, 1)", self.min_transparency),
            ));
        }
        if self.max_intervals < 1 {
            return Err(Error::invalid("max intervals", "must be at least 1"));
        }
        if self.background.iter().any(|c| !c.is_finite()) {
            return Err(Error::invalid("background", "must be finite"));
        }
        if let Some(s) = &self.shade {
            if self.blend.is_projection() {
                return Err(Error::invalid(
                    "shading",
                    "applies to composite blending only (a MIP / minIP pixel shows one value)",
                ));
            }
            s.validate()?;
        }
        Ok(())
    }
}

/// A rendered image: linear RGB with the background composited, and the volume's own
/// coverage `1 − T` in the alpha channel. Row 0 is the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// `width·height` pixels, row-major.
    pub pixels: Vec<[f32; 4]>,
}

impl Image {
    /// The pixel at `(x, y)`.
    pub fn get(&self, x: u32, y: u32) -> [f32; 4] {
        self.pixels[(y * self.width + x) as usize]
    }

    /// Eight-bit RGBA for a PNG; opaque, since the background is composited.
    pub fn to_rgba8(&self) -> image::RgbaImage {
        let mut out = image::RgbaImage::new(self.width, self.height);
        for (o, p) in out.pixels_mut().zip(&self.pixels) {
            let c = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
            *o = image::Rgba([c(p[0]), c(p[1]), c(p[2]), 255]);
        }
        out
    }
}

/// Counters of one rendering.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct RenderStats {
    /// Rays cast (one per pixel).
    pub rays: u64,
    /// Rays that hit the volume's bounds.
    pub rays_hit: u64,
    /// Integrand evaluations (trilinear interpolation + colormap lookup).
    pub evaluations: u64,
    /// Most evaluations of one ray.
    pub max_ray_evaluations: u32,
    /// Adaptive refinement passes, summed over rays.
    pub passes: u64,
    /// Rays stopped by early termination.
    pub terminated: u64,
    /// Empty-space skipping: occupancy blocks visited, summed over rays.
    pub skip_blocks: u64,
    /// Empty-space skipping: ray length skipped, in voxels, summed over rays.
    pub skipped_voxels: f64,
    /// Ray length inside the volume's bounds, in voxels, summed over rays.
    pub clipped_voxels: f64,
    /// Wall time of the rendering in milliseconds.
    pub ms: f64,
}

impl RenderStats {
    fn add(&mut self, o: &RenderStats) {
        self.rays += o.rays;
        self.rays_hit += o.rays_hit;
        self.evaluations += o.evaluations;
        self.max_ray_evaluations = self.max_ray_evaluations.max(o.max_ray_evaluations);
        self.passes += o.passes;
        self.terminated += o.terminated;
        self.skip_blocks += o.skip_blocks;
        self.skipped_voxels += o.skipped_voxels;
        self.clipped_voxels += o.clipped_voxels;
    }

    /// Evaluations per cast ray.
    pub fn evaluations_per_ray(&self) -> f64 {
        self.evaluations as f64 / self.rays.max(1) as f64
    }
}

/// An image and how it was made.
#[derive(Clone, Debug)]
pub struct Rendered {
    pub image: Image,
    pub stats: RenderStats,
}

/// What a rendering looks at: a volume, its colormap, a camera and an image size, and
/// optionally the occupancy grid for empty-space skipping.
#[derive(Clone, Copy, Debug)]
pub struct Scene<'a> {
    pub volume: &'a Volume,
    pub tf: &'a TransferFunction,
    pub camera: Camera,
    pub width: u32,
    pub height: u32,
    pub skip: Option<&'a Occupancy>,
    /// The further channels of a stack (channel 1, 2, …) with their colormaps, same
    /// dims and voxel type as `volume` (channel 0); empty for one channel. Channels
    /// add as densities ([`crate::core::channels`]); composite only.
    pub more_channels: &'a [(&'a Volume, &'a TransferFunction)],
}

/// The ray's way into voxel space, computed once per image.
#[derive(Clone, Copy, Debug)]
struct RayMap {
    /// `None` for a spacing diagonal (the wave-1 path), else `A⁻¹`.
    voxel_from_world: Option<DMat4>,
    /// The grid's voxel-space box `[0, dims − 1]`.
    grid: ([f32; 3], [f32; 3]),
}

impl RayMap {
    fn new(volume: &Volume) -> Self {
        let m = volume.world_from_voxel();
        let voxel_from_world = (!crate::core::world::is_spacing_diagonal(&m)).then(|| m.inverse());
        let hi = volume.dims().map(|n| (n - 1) as f32);
        RayMap {
            voxel_from_world,
            grid: ([0.0; 3], hi),
        }
    }
}

/// Per-ray scratch space reused within a thread.
#[derive(Default)]
struct Scratch {
    ws: Workspace,
    spans: Vec<(f64, f64)>,
}

impl<'a> Scene<'a> {
    /// A scene without empty-space skipping.
    pub fn new(
        volume: &'a Volume,
        tf: &'a TransferFunction,
        camera: Camera,
        width: u32,
        height: u32,
    ) -> Self {
        Scene {
            volume,
            tf,
            camera,
            width,
            height,
            skip: None,
            more_channels: &[],
        }
    }

    /// The matrix turning index-space gradients into world-space normals: the inverse
    /// transpose of the volume's affine ([`crate::core::shade::NormalMatrix`]).
    pub fn normal_from_voxel(&self) -> NormalMatrix {
        normal_from_affine(&self.volume.world_from_voxel())
    }

    /// The same scene with further channels (see [`Scene::more_channels`]).
    pub fn with_channels(mut self, more: &'a [(&'a Volume, &'a TransferFunction)]) -> Self {
        self.more_channels = more;
        self
    }

    /// The same scene, skipping the blocks `occupancy` marks empty.
    pub fn with_skip(mut self, occupancy: &'a Occupancy) -> Self {
        self.skip = Some(occupancy);
        self
    }

    /// Integrates the ray through pixel `(px, py)`; returns the pixel and adds to
    /// `stats`.
    #[allow(clippy::too_many_arguments)]
    fn trace<F: Integrand>(
        &self,
        field: &F,
        map: &RayMap,
        px: u32,
        py: u32,
        opts: &RenderOptions,
        scratch: &mut Scratch,
        stats: &mut RenderStats,
    ) -> [f32; 4] {
        let spacing = Vec3::from(self.volume.spacing());
        let voxel = spacing.min_element() as f64;
        let (o, d) = self
            .camera
            .ray(px as f32, py as f32, self.width, self.height);
        stats.rays += 1;
        let bg = opts.background;
        let background = [bg[0], bg[1], bg[2], 0.0];
        let (os, ds, hit) = match map.voxel_from_world {
            None => (
                o / spacing,
                d / spacing,
                clip(o, d, self.volume.world_bounds()),
            ),
            Some(inv) => {
                let os = inv.transform_point3(o.as_dvec3()).as_vec3();
                let ds = inv.transform_vector3(d.as_dvec3()).as_vec3();
                (os, ds, clip(os, ds, map.grid))
            }
        };
        let Some((t0, t1)) = hit else {
            return background;
        };
        stats.rays_hit += 1;
        stats.clipped_voxels += (t1 - t0) / voxel;
        scratch.spans.clear();
        match self.skip {
            Some(occ) => {
                let c = occ.spans(os, ds, t0, t1, &mut scratch.spans);
                stats.skip_blocks += c.blocks as u64;
                stats.skipped_voxels += c.skipped / voxel;
            }
            None => scratch.spans.push((t0, t1)),
        }
        if opts.blend.is_projection() {
            return project(field, os, ds, &scratch.spans, opts, voxel, stats);
        }
        // The headlight: from the eye along the ray (two-sided, so the sign is free).
        let n = self.normal_from_voxel();
        let light = (-d).to_array();
        let f = |s: f64| {
            let p = (os + (s as f32) * ds).to_array();
            match &opts.shade {
                Some(sh) => field.sample_shaded(p, sh, &n, light),
                None => field.sample(p),
            }
        };
        let r: Integral = match opts.mode {
            Mode::Standard => integrate::standard(
                &scratch.spans,
                &StandardParams {
                    step: opts.step as f64 * voxel,
                    min_transparency: opts.min_transparency,
                },
                f,
            ),
            Mode::Adaptive => integrate::adaptive(
                &mut scratch.ws,
                &scratch.spans,
                &AdaptiveParams {
                    initial_step: opts.initial_step as f64 * voxel,
                    ctol: opts.ctol,
                    min_transparency: opts.min_transparency,
                    max_depth: opts.max_depth,
                    max_intervals: opts.max_intervals,
                },
                f,
            ),
        };
        stats.evaluations += r.evaluations as u64;
        stats.max_ray_evaluations = stats.max_ray_evaluations.max(r.evaluations);
        stats.passes += r.passes as u64;
        stats.terminated += r.terminated as u64;
        let t = r.transparency as f32;
        [
            r.color[0] as f32 + t * bg[0],
            r.color[1] as f32 + t * bg[1],
            r.color[2] as f32 + t * bg[2],
            1.0 - t,
        ]
    }

    /// Renders the image, parallel over tiles. `progress` is called with the number of
    /// pixels of each finished tile.
    pub fn render(
        &self,
        opts: &RenderOptions,
        progress: Option<&(dyn Fn(u64) + Sync)>,
    ) -> Result<Rendered> {
        opts.validate()?;
        if self.width == 0 || self.height == 0 {
            return Err(Error::invalid(
                "image size",
                format!("{}x{}; both must be at least 1", self.width, self.height),
            ));
        }
        let start = Instant::now();
        if !self.more_channels.is_empty() {
            if self.volume.resident().is_some() {
                return Err(Error::invalid(
                    "channels",
                    "a stack of chunk-backed volumes is not supported; load the channels whole",
                ));
            }
            return self.render_channels(opts, progress, start);
        }
        let resident = self.volume.resident();
        let (pixels, mut stats) = match self.volume.data() {
            // A chunk-backed volume reads its samples through the chunks in memory.
            _ if resident.is_some() => self.render_tiles(
                &Field::new(self.volume, resident.expect("checked"), self.tf),
                opts,
                progress,
            ),
            VoxelData::U8(d) => self.render_tiles(
                &Field::new(self.volume, d.as_slice(), self.tf),
                opts,
                progress,
            ),
            VoxelData::U16(d) => self.render_tiles(
                &Field::new(self.volume, d.as_slice(), self.tf),
                opts,
                progress,
            ),
            VoxelData::F32(d) => self.render_tiles(
                &Field::new(self.volume, d.as_slice(), self.tf),
                opts,
                progress,
            ),
        };
        stats.ms = start.elapsed().as_secs_f64() * 1e3;
        Ok(Rendered {
            image: Image {
                width: self.width,
                height: self.height,
                pixels,
            },
            stats,
        })
    }

    /// [`Scene::render`] of a stack: every channel's field, summed.
    fn render_channels(
        &self,
        opts: &RenderOptions,
        progress: Option<&(dyn Fn(u64) + Sync)>,
        start: Instant,
    ) -> Result<Rendered> {
        if opts.blend.is_projection() {
            return Err(Error::invalid(
                "blend",
                format!(
                    "{} of {} channels is not supported; use composite",
                    opts.blend,
                    1 + self.more_channels.len()
                ),
            ));
        }
        let layers: Vec<(&Volume, &TransferFunction)> = std::iter::once((self.volume, self.tf))
            .chain(self.more_channels.iter().copied())
            .collect();
        for (c, (v, _)) in layers.iter().enumerate() {
            if v.dims() != self.volume.dims() || v.voxel_type() != self.volume.voxel_type() {
                return Err(Error::invalid(
                    format!("channel {c}"),
                    "dims and voxel type must equal channel 0's",
                ));
            }
        }
        macro_rules! fields {
            ($ty:ident) => {
                MultiField {
                    fields: layers
                        .iter()
                        .filter_map(|(v, tf)| match v.data() {
                            VoxelData::$ty(d) => Some(Field::new(v, d.as_slice(), *tf)),
                            _ => None,
                        })
                        .collect(),
                }
            };
        }
        let (pixels, mut stats) = match self.volume.data() {
            VoxelData::U8(_) => self.render_tiles(&fields!(U8), opts, progress),
            VoxelData::U16(_) => self.render_tiles(&fields!(U16), opts, progress),
            VoxelData::F32(_) => self.render_tiles(&fields!(F32), opts, progress),
        };
        stats.ms = start.elapsed().as_secs_f64() * 1e3;
        Ok(Rendered {
            image: Image {
                width: self.width,
                height: self.height,
                pixels,
            },
            stats,
        })
    }

    /// The tile loop for one voxel type.
    fn render_tiles<F: Integrand>(
        &self,
        field: &F,
        opts: &RenderOptions,
        progress: Option<&(dyn Fn(u64) + Sync)>,
    ) -> (Vec<[f32; 4]>, RenderStats) {
        let (tx, ty) = (self.width.div_ceil(TILE), self.height.div_ceil(TILE));
        let map = RayMap::new(self.volume);
        let tiles: Vec<(u32, Vec<[f32; 4]>, RenderStats)> = (0..tx * ty)
            .into_par_iter()
            .map_init(Scratch::default, |scratch, t| {
                let (x0, y0) = ((t % tx) * TILE, (t / tx) * TILE);
                let (x1, y1) = ((x0 + TILE).min(self.width), (y0 + TILE).min(self.height));
                let mut stats = RenderStats::default();
                let mut px = Vec::with_capacity(((x1 - x0) * (y1 - y0)) as usize);
                for y in y0..y1 {
                    for x in x0..x1 {
                        px.push(self.trace(field, &map, x, y, opts, scratch, &mut stats));
                    }
                }
                if let Some(p) = progress {
                    p(px.len() as u64);
                }
                (t, px, stats)
            })
            .collect();
        let mut pixels = vec![[0f32; 4]; (self.width * self.height) as usize];
        let mut stats = RenderStats::default();
        for (t, px, s) in &tiles {
            stats.add(s);
            let (x0, y0) = ((t % tx) * TILE, (t / tx) * TILE);
            let w = (x0 + TILE).min(self.width) - x0;
            for (i, p) in px.iter().enumerate() {
                let (x, y) = (x0 + i as u32 % w, y0 + i as u32 / w);
                pixels[(y * self.width + x) as usize] = *p;
            }
        }
        (pixels, stats)
    }
}

/// A MIP / minIP ray: the extreme value sampled at `t0, t0 + h, …` and `t1` of each
/// span (`h` = `opts.step` voxels), mapped through the colormap without opacity
/// correction and put over the background. A ray with no sample shows the background.
fn project<F: Integrand>(
    field: &F,
    os: Vec3,
    ds: Vec3,
    spans: &[(f64, f64)],
    opts: &RenderOptions,
    voxel: f64,
    stats: &mut RenderStats,
) -> [f32; 4] {
    let h = opts.step as f64 * voxel;
    let max = opts.blend == Blend::Mip;
    let mut best: Option<f32> = None;
    let mut n = 0u32;
    for &(a, b) in spans {
        let steps = ((b - a) / h).floor() as u64;
        for k in 0..=steps + 1 {
            let s = if k > steps { b } else { a + k as f64 * h };
            let v = field.value((os + (s as f32) * ds).to_array());
            n += 1;
            best = Some(match best {
                Some(x) if max => x.max(v),
                Some(x) => x.min(v),
                None => v,
            });
        }
    }
    stats.evaluations += n as u64;
    stats.max_ray_evaluations = stats.max_ray_evaluations.max(n);
    let bg = opts.background;
    let Some(v) = best else {
        return [bg[0], bg[1], bg[2], 0.0];
    };
    let [r, g, b, a] = field.colour(v);
    let a = a.clamp(0.0, 1.0);
    [
        r * a + (1.0 - a) * bg[0],
        g * a + (1.0 - a) * bg[1],
        b * a + (1.0 - a) * bg[2],
        a,
    ]
}

/// The parameter interval `[t0, t1]` (`t0 ≥ 0`) where the ray `o + t·d` lies inside the
/// box, or `None` when it misses.
pub fn clip(o: Vec3, d: Vec3, bounds: ([f32; 3], [f32; 3])) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        let (lo, hi) = (bounds.0[a] as f64, bounds.1[a] as f64);
        let (oa, da) = (o[a] as f64, d[a] as f64);
        if da.abs() < 1e-30 {
            if oa < lo || oa > hi {
                return None;
            }
            continue;
        }
        let (mut ta, mut tb) = ((lo - oa) / da, (hi - oa) / da);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        t0 = t0.max(ta);
        t1 = t1.min(tb);
    }
    (t1 > t0).then_some((t0, t1))
}

/// The reference image for tests of the GPU path: standard mode with a step of
/// [`REFERENCE_STEP`] voxels, trapezoid rule, no early termination, no skipping.
///
/// It integrates every cell. The GPU path draws only the bricks, so cells below the
/// relevance threshold are missing there; to compare at a threshold well above 0, render
/// the reference over exactly those cells with
/// `Scene::new(..).with_skip(&Occupancy::from_bricks(bricks, volume.cell_dims(), 1))`
/// and the options of this function.
pub fn reference_image(
    volume: &Volume,
    tf: &TransferFunction,
    camera: &Camera,
    width: u32,
    height: u32,
    background: [f32; 3],
) -> Result<Image> {
    reference_image_blend(
        volume,
        tf,
        camera,
        (width, height),
        background,
        Blend::Composite,
    )
}

/// [`reference_image`] in any blend mode (projections sample every
/// [`REFERENCE_STEP`] voxels).
pub fn reference_image_blend(
    volume: &Volume,
    tf: &TransferFunction,
    camera: &Camera,
    (width, height): (u32, u32),
    background: [f32; 3],
    blend: Blend,
) -> Result<Image> {
    let opts = RenderOptions {
        mode: Mode::Standard,
        step: REFERENCE_STEP,
        min_transparency: 0.0,
        background,
        blend,
        ..RenderOptions::default()
    };
    Ok(Scene::new(volume, tf, *camera, width, height)
        .render(&opts, None)?
        .image)
}

/// [`reference_image`] of a stack: `layers[0]` and the further channels
/// ([`Scene::with_channels`]), composite.
pub fn reference_image_channels(
    layers: &[(&Volume, &TransferFunction)],
    camera: &Camera,
    (width, height): (u32, u32),
    background: [f32; 3],
) -> Result<Image> {
    let Some(((volume, tf), more)) = layers.split_first() else {
        return Err(Error::invalid("channels", "no channel given"));
    };
    let opts = RenderOptions {
        mode: Mode::Standard,
        step: REFERENCE_STEP,
        min_transparency: 0.0,
        background,
        ..RenderOptions::default()
    };
    Ok(Scene::new(volume, tf, *camera, width, height)
        .with_channels(more)
        .render(&opts, None)?
        .image)
}
