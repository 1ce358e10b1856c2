//! `Volume`: a grid of scalar samples (x fastest) with physical spacing.
//!
//! Samples sit at grid points; a cell is the box between 2×2×2 neighbouring samples,
//! so a volume of `n` samples per axis has `n − 1` cells on that axis.

use super::error::{Error, Result};

/// Largest number of samples we accept in one volume (2^36, 64 Gi samples): anything
/// above is a typo in the dimensions rather than a data set.
pub const MAX_SAMPLES: u64 = 1 << 36;

/// The scalar type of the samples as stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum VoxelType {
    U8,
    U16,
    F32,
}

impl VoxelType {
    /// Bytes per stored sample.
    pub fn size(self) -> usize {
        match self {
            VoxelType::U8 => 1,
            VoxelType::U16 => 2,
            VoxelType::F32 => 4,
        }
    }

    /// Bytes per texel on the GPU: u8 stays 8-bit, u16 and f32 become 16-bit unorm.
    pub fn texel_size(self) -> usize {
        match self {
            VoxelType::U8 => 1,
            VoxelType::U16 | VoxelType::F32 => 2,
        }
    }

    /// Parses `u8`, `u16` or `f32`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "u8" | "uint8" => Ok(VoxelType::U8),
            "u16" | "uint16" => Ok(VoxelType::U16),
            "f32" | "float" | "float32" => Ok(VoxelType::F32),
            other => Err(Error::invalid(
                "voxel type",
                format!("`{other}` is not one of u8, u16, f32"),
            )),
        }
    }
}

impl std::fmt::Display for VoxelType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            VoxelType::U8 => "u8",
            VoxelType::U16 => "u16",
            VoxelType::F32 => "f32",
        })
    }
}

/// The samples, in their stored type.
#[derive(Clone, Debug)]
pub enum VoxelData {
    U8(Vec<u8>),
    U16(Vec<u16>),
    F32(Vec<f32>),
}

impl VoxelData {
    /// Number of samples.
    pub fn len(&self) -> usize {
        match self {
            VoxelData::U8(v) => v.len(),
            VoxelData::U16(v) => v.len(),
            VoxelData::F32(v) => v.len(),
        }
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The stored type.
    pub fn voxel_type(&self) -> VoxelType {
        match self {
            VoxelData::U8(_) => VoxelType::U8,
            VoxelData::U16(_) => VoxelType::U16,
            VoxelData::F32(_) => VoxelType::F32,
        }
    }
}

/// A scalar volume: `dims` samples per axis, x fastest, with physical `spacing`.
#[derive(Clone, Debug)]
pub struct Volume {
    dims: [usize; 3],
    spacing: [f32; 3],
    data: VoxelData,
    range: (f32, f32),
    /// Sample index → world (SPEC §13); the spacing diagonal unless a header gives more.
    world_from_voxel: glam::DMat4,
    /// The named anatomical space of the world axes, when the file gives one.
    space: Option<super::anatomy::AnatomicalSpace>,
    /// For a chunk-backed volume: the chunks in memory (`data` is then empty).
    resident: Option<std::sync::Arc<super::resident::Resident>>,
}

/// Checks that `dims` describe a volume with at least one cell and a sane sample count.
pub fn validate_dims(dims: [usize; 3]) -> Result<u64> {
    for (axis, &n) in ["x", "y", "z"].iter().zip(&dims) {
        if n < 2 {
            return Err(Error::invalid(
                format!("dims.{axis}"),
                format!("{n} samples; a volume needs at least 2 samples per axis (one cell)"),
            ));
        }
    }
    let count = dims
        .iter()
        .try_fold(1u64, |acc, &n| acc.checked_mul(n as u64))
        .filter(|&c| c <= MAX_SAMPLES)
        .ok_or_else(|| {
            Error::invalid(
                "dims",
                format!(
                    "{}x{}x{} samples is more than the {} samples we accept",
                    dims[0], dims[1], dims[2], MAX_SAMPLES
                ),
            )
        })?;
    Ok(count)
}

/// Smallest and largest spacing component we accept. The geometry (bounds, camera,
/// slicing, ray caster) is f32 in world units: squared lengths of volumes up to 2^16
/// samples per axis must stay normal and finite, and depth precision must hold, so
/// 1e-12..=1e12 keeps every product well inside f32 (real data: nanometres to
/// kilometres in any unit).
pub const SPACING_RANGE: (f32, f32) = (1e-12, 1e12);

/// Checks that every spacing component is finite and within [`SPACING_RANGE`], and
/// that the components are within a factor 1e6 of each other (a thinner voxel makes
/// the volume a plane for the f32 camera).
pub fn validate_spacing(spacing: [f32; 3]) -> Result<()> {
    let (min, max) = SPACING_RANGE;
    for (axis, &s) in ["x", "y", "z"].iter().zip(&spacing) {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::invalid(
                format!("spacing.{axis}"),
                format!("{s}; spacing must be finite and positive"),
            ));
        }
        if !(min..=max).contains(&s) {
            return Err(Error::invalid(
                format!("spacing.{axis}"),
                format!(
                    "{s:e}; spacing must lie in {min:e}..={max:e} (f32 geometry); \
                     rescale the unit"
                ),
            ));
        }
    }
    let (lo, hi) = spacing
        .iter()
        .fold((f32::INFINITY, 0f32), |(a, b), &s| (a.min(s), b.max(s)));
    if hi / lo > 1e6 {
        return Err(Error::invalid(
            "spacing",
            format!("{spacing:?}: components differ by more than a factor 1e6"),
        ));
    }
    Ok(())
}

impl Volume {
    /// A volume from its samples. Fails when the sample count does not match `dims`,
    /// when a dimension is below 2, when spacing is not positive, or when float data
    /// holds NaN or infinity.
    pub fn new(dims: [usize; 3], spacing: [f32; 3], data: VoxelData) -> Result<Self> {
        let count = validate_dims(dims)?;
        validate_spacing(spacing)?;
        if data.len() as u64 != count {
            return Err(Error::invalid(
                "data",
                format!(
                    "{} samples given for dims {}x{}x{} ({} expected)",
                    data.len(),
                    dims[0],
                    dims[1],
                    dims[2],
                    count
                ),
            ));
        }
        let range = scalar_range(&data)?;
        Ok(Volume {
            dims,
            spacing,
            data,
            range,
            world_from_voxel: super::world::spacing_diagonal(spacing),
            space: None,
            resident: None,
        })
    }

    /// The anatomical space the world axes are named in (RAS, LPS, …), if any.
    pub fn anatomical_space(&self) -> Option<super::anatomy::AnatomicalSpace> {
        self.space
    }

    /// Names the world axes (readers: NIfTI RAS+, NRRD `space`, MetaImage LPS).
    pub fn set_anatomical_space(&mut self, space: Option<super::anatomy::AnatomicalSpace>) {
        self.space = space;
    }

    /// A chunk-backed volume: the samples are the chunks of `resident` (some absent;
    /// see [`super::resident`]), the value range the chunk index's, and the affine
    /// `world_from_voxel`. [`Volume::data`] is empty for it.
    pub fn from_resident(
        resident: std::sync::Arc<super::resident::Resident>,
        world_from_voxel: glam::DMat4,
    ) -> Result<Self> {
        let ix = resident.index();
        let dims = ix.dims;
        validate_dims(dims)?;
        let data = match ix.voxel_type {
            VoxelType::U8 => VoxelData::U8(Vec::new()),
            VoxelType::U16 => VoxelData::U16(Vec::new()),
            VoxelType::F32 => VoxelData::F32(Vec::new()),
        };
        let mut v = Volume {
            dims,
            spacing: [1.0; 3],
            data,
            range: ix.range,
            world_from_voxel: super::world::spacing_diagonal([1.0; 3]),
            space: None,
            resident: None,
        };
        v.set_world_from_voxel(world_from_voxel)?;
        v.resident = Some(resident);
        Ok(v)
    }

    /// The chunks in memory of a chunk-backed volume ([`Volume::from_resident`]).
    pub fn resident(&self) -> Option<&super::resident::Resident> {
        self.resident.as_deref()
    }

    /// The affine from sample index (i, j, k) to world coordinates (SPEC §13), f64
    /// (see [`super::world`] for why). [`Volume::new`] sets the spacing diagonal.
    pub fn world_from_voxel(&self) -> glam::DMat4 {
        self.world_from_voxel
    }

    /// Replaces the affine. `spacing()` becomes the lengths of its direction columns
    /// (the physical distance between samples per index axis), validated as in
    /// [`Volume::new`]. Fails on a non-finite, non-affine or singular matrix and
    /// leaves the volume unchanged then.
    pub fn set_world_from_voxel(&mut self, m: glam::DMat4) -> Result<()> {
        super::world::validate(&m, "world_from_voxel")?;
        let spacing = super::world::column_lengths(&m).map(|l| l as f32);
        validate_spacing(spacing)?;
        self.spacing = spacing;
        self.world_from_voxel = m;
        Ok(())
    }

    /// Samples per axis.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Cells per axis (`dims − 1`).
    pub fn cell_dims(&self) -> [usize; 3] {
        self.dims.map(|n| n - 1)
    }

    /// Total number of cells.
    pub fn cell_count(&self) -> u64 {
        self.cell_dims().iter().map(|&n| n as u64).product()
    }

    /// Physical distance between samples per axis.
    pub fn spacing(&self) -> [f32; 3] {
        self.spacing
    }

    /// The samples; empty for a chunk-backed volume (see [`Volume::resident`]).
    pub fn data(&self) -> &VoxelData {
        &self.data
    }

    /// The stored voxel type.
    pub fn voxel_type(&self) -> VoxelType {
        self.data.voxel_type()
    }

    /// Smallest and largest sample value.
    pub fn range(&self) -> (f32, f32) {
        self.range
    }

    /// Linear index of sample (i, j, k).
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Sample (i, j, k) in data units.
    #[inline]
    pub fn value(&self, i: usize, j: usize, k: usize) -> f32 {
        if let Some(r) = &self.resident {
            return r.value(i, j, k);
        }
        let n = self.index(i, j, k);
        match &self.data {
            VoxelData::U8(v) => v[n] as f32,
            VoxelData::U16(v) => v[n] as f32,
            VoxelData::F32(v) => v[n],
        }
    }

    /// Trilinear interpolation at `p` in sample coordinates (sample (i,j,k) at (i,j,k));
    /// `p` is clamped to the grid.
    pub fn trilinear(&self, p: [f32; 3]) -> f32 {
        let mut base = [0usize; 3];
        let mut frac = [0f32; 3];
        for a in 0..3 {
            let max = (self.dims[a] - 1) as f32;
            let x = p[a].clamp(0.0, max);
            let i = (x.floor() as usize).min(self.dims[a] - 2);
            base[a] = i;
            frac[a] = x - i as f32;
        }
        let [i, j, k] = base;
        let [fx, fy, fz] = frac;
        let c = |di: usize, dj: usize, dk: usize| self.value(i + di, j + dj, k + dk);
        let x00 = c(0, 0, 0) + fx * (c(1, 0, 0) - c(0, 0, 0));
        let x10 = c(0, 1, 0) + fx * (c(1, 1, 0) - c(0, 1, 0));
        let x01 = c(0, 0, 1) + fx * (c(1, 0, 1) - c(0, 0, 1));
        let x11 = c(0, 1, 1) + fx * (c(1, 1, 1) - c(0, 1, 1));
        let y0 = x00 + fy * (x10 - x00);
        let y1 = x01 + fy * (x11 - x01);
        y0 + fz * (y1 - y0)
    }

    /// Lower and upper corner of the volume's world bounding box: the box of the grid's
    /// 8 corners under [`Volume::world_from_voxel`]. For a spacing diagonal, sample
    /// (i,j,k) sits at (i·sx, j·sy, k·sz) and this is computed in f32 as in wave 1.
    pub fn world_bounds(&self) -> ([f32; 3], [f32; 3]) {
        if super::world::is_spacing_diagonal(&self.world_from_voxel) {
            let hi = [0, 1, 2].map(|a| (self.dims[a] - 1) as f32 * self.spacing[a]);
            return ([0.0; 3], hi);
        }
        let (lo, hi) = super::world::bounds(&self.world_from_voxel, self.dims);
        (lo.map(|x| x as f32), hi.map(|x| x as f32))
    }

    /// Bytes of the stored samples (of the chunks in memory, for a chunk-backed volume).
    pub fn bytes(&self) -> u64 {
        if let Some(r) = &self.resident {
            return r.resident_bytes();
        }
        self.data.len() as u64 * self.voxel_type().size() as u64
    }

    /// How a GPU texel (unorm in 0..1) maps back to data units: `value = scale·t + offset`.
    pub fn texel_to_value(&self) -> (f32, f32) {
        match self.voxel_type() {
            VoxelType::U8 => (255.0, 0.0),
            VoxelType::U16 => (65535.0, 0.0),
            VoxelType::F32 => {
                let (lo, hi) = self.range;
                ((hi - lo).max(f32::MIN_POSITIVE), lo)
            }
        }
    }

    /// Writes the samples of the box `lo .. lo + size` (sample coordinates) as GPU texels
    /// (little-endian, x fastest) into `out`, which must hold
    /// `size.x·size.y·size.z·texel_size` bytes. Float data is normalised over the
    /// volume's range into u16.
    /// [`Volume::write_texels`] for a box that may reach outside the grid (a brick
    /// with its ghost margin): indices are clamped to the grid, so texels outside the
    /// volume replicate its face samples — the trilinear field's own clamping, which
    /// keeps central differences at the faces equal to the ray caster's.
    pub fn write_texels_clamped(&self, lo: [i64; 3], size: [usize; 3], out: &mut [u8]) {
        let dims = self.dims;
        let inside = (0..3).all(|a| lo[a] >= 0 && lo[a] as usize + size[a] <= dims[a]);
        if inside {
            return self.write_texels(lo.map(|x| x as usize), size, out);
        }
        let ts = self.voxel_type().texel_size();
        let row = size[0] * ts;
        debug_assert_eq!(out.len(), row * size[1] * size[2]);
        let clamp = |x: i64, n: usize| x.clamp(0, n as i64 - 1) as usize;
        // The x run inside the grid, and how many texels pad it on each side.
        let x0 = clamp(lo[0], dims[0]);
        let x1 = clamp(lo[0] + size[0] as i64 - 1, dims[0]);
        let left = (x0 as i64 - lo[0]).clamp(0, size[0] as i64) as usize;
        let run = (x1 + 1 - x0).min(size[0] - left);
        let mut o = 0;
        for k in 0..size[2] {
            let z = clamp(lo[2] + k as i64, dims[2]);
            for j in 0..size[1] {
                let y = clamp(lo[1] + j as i64, dims[1]);
                let dst = &mut out[o..o + row];
                self.write_texels(
                    [x0, y, z],
                    [run, 1, 1],
                    &mut dst[left * ts..(left + run) * ts],
                );
                let (first, last) = (left * ts, (left + run - 1) * ts);
                for i in 0..left {
                    dst.copy_within(first..first + ts, i * ts);
                }
                for i in left + run..size[0] {
                    dst.copy_within(last..last + ts, i * ts);
                }
                o += row;
            }
        }
    }

    pub fn write_texels(&self, lo: [usize; 3], size: [usize; 3], out: &mut [u8]) {
        let ts = self.voxel_type().texel_size();
        debug_assert_eq!(out.len(), size[0] * size[1] * size[2] * ts);
        if let Some(r) = &self.resident {
            return r.write_texels(lo, size, self.range, out);
        }
        let row = size[0];
        let (lo_v, hi_v) = self.range;
        let inv = if hi_v > lo_v {
            1.0 / (hi_v - lo_v)
        } else {
            0.0
        };
        let mut o = 0;
        for k in 0..size[2] {
            for j in 0..size[1] {
                let start = self.index(lo[0], lo[1] + j, lo[2] + k);
                let dst = &mut out[o..o + row * ts];
                match &self.data {
                    VoxelData::U8(v) => dst.copy_from_slice(&v[start..start + row]),
                    VoxelData::U16(v) => {
                        for (d, s) in dst.chunks_exact_mut(2).zip(&v[start..start + row]) {
                            d.copy_from_slice(&s.to_le_bytes());
                        }
                    }
                    VoxelData::F32(v) => {
                        for (d, s) in dst.chunks_exact_mut(2).zip(&v[start..start + row]) {
                            let t = ((s - lo_v) * inv).clamp(0.0, 1.0);
                            let q = (t * 65535.0).round() as u16;
                            d.copy_from_slice(&q.to_le_bytes());
                        }
                    }
                }
                o += row * ts;
            }
        }
    }
}

fn scalar_range(data: &VoxelData) -> Result<(f32, f32)> {
    use rayon::prelude::*;
    fn fold<T: Copy + Send + Sync>(v: &[T], f: impl Fn(T) -> f32 + Sync) -> (f32, f32) {
        v.par_chunks(1 << 16)
            .map(|c| {
                c.iter()
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| {
                        let x = f(x);
                        (lo.min(x), hi.max(x))
                    })
            })
            .reduce(
                || (f32::INFINITY, f32::NEG_INFINITY),
                |a, b| (a.0.min(b.0), a.1.max(b.1)),
            )
    }
    let range = match data {
        VoxelData::U8(v) => fold(v, |x| x as f32),
        VoxelData::U16(v) => fold(v, |x| x as f32),
        VoxelData::F32(v) => {
            if let Some(pos) = v.par_iter().position_any(|x| !x.is_finite()) {
                return Err(Error::invalid(
                    "data",
                    format!(
                        "sample {pos} is {} (NaN and infinity are not accepted)",
                        v[pos]
                    ),
                ));
            }
            let (lo, hi) = fold(v, |x| x);
            check_span(lo, hi)?;
            (lo, hi)
        }
    };
    Ok(range)
}

/// Smallest non-zero value span of f32 data we accept: the GPU maps the range to
/// 65535 unorm steps and back in f32, which must stay in the normal range.
pub const MIN_F32_SPAN: f32 = f32::MIN_POSITIVE * 65536.0;

/// Refuses f32 data whose value span `hi − lo` is not a finite f32 (every consumer
/// computes `(v − lo)/(hi − lo)` in f32: relevance, GPU and ray caster would disagree)
/// or is positive but below [`MIN_F32_SPAN`] (subnormal arithmetic: black images).
pub fn check_span(lo: f32, hi: f32) -> Result<()> {
    let span = hi - lo;
    if !span.is_finite() {
        return Err(Error::invalid(
            "data",
            format!(
                "sample values span {lo:e}..={hi:e}, wider than f32 arithmetic allows \
                 (hi − lo overflows); rescale the data to within ±1.7e38"
            ),
        ));
    }
    if span > 0.0 && span < MIN_F32_SPAN {
        return Err(Error::invalid(
            "data",
            format!(
                "sample values span only {span:e} ({lo:e}..={hi:e}), below f32's normal \
                 range ({MIN_F32_SPAN:e} needed); rescale the data"
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamped_texels_replicate_the_faces() {
        let dims = [5usize, 4, 3];
        let n = dims.iter().product::<usize>();
        let data: Vec<u16> = (0..n as u16).map(|i| i * 7 + 1).collect();
        let v = Volume::new(dims, [1.0; 3], VoxelData::U16(data)).unwrap();
        for (lo, size) in [
            ([-1i64, -1, -1], [7usize, 6, 5]),
            ([2, 1, 0], [3, 2, 2]),
            ([3, -1, 1], [3, 3, 3]),
            ([-1, 2, -1], [2, 3, 2]),
        ] {
            let mut out = vec![0u8; size.iter().product::<usize>() * 2];
            v.write_texels_clamped(lo, size, &mut out);
            let mut o = 0;
            for k in 0..size[2] {
                for j in 0..size[1] {
                    for i in 0..size[0] {
                        let c = |x: i64, a: usize| x.clamp(0, dims[a] as i64 - 1) as usize;
                        let want = v.value(
                            c(lo[0] + i as i64, 0),
                            c(lo[1] + j as i64, 1),
                            c(lo[2] + k as i64, 2),
                        );
                        let got = u16::from_le_bytes([out[o], out[o + 1]]);
                        assert_eq!(got as f32, want, "{lo:?} {size:?} at {i},{j},{k}");
                        o += 2;
                    }
                }
            }
        }
    }

    #[test]
    fn rejects_wrong_sample_count_and_thin_dims() {
        assert!(Volume::new([2, 2, 2], [1.0; 3], VoxelData::U8(vec![0; 7])).is_err());
        let e = Volume::new([1, 2, 2], [1.0; 3], VoxelData::U8(vec![0; 4])).unwrap_err();
        assert!(e.to_string().contains("dims.x"), "{e}");
        let e = Volume::new([2, 2, 2], [0.0, 1.0, 1.0], VoxelData::U8(vec![0; 8])).unwrap_err();
        assert!(e.to_string().contains("spacing.x"), "{e}");
        let e = Volume::new(
            [2, 2, 2],
            [1.0; 3],
            VoxelData::F32(vec![0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        )
        .unwrap_err();
        assert!(e.to_string().contains("sample 1"), "{e}");
    }

    #[test]
    fn f32_spans_that_break_f32_arithmetic_are_refused() {
        let f = |a: f32, b: f32| {
            let mut v = vec![a; 8];
            v[7] = b;
            Volume::new([2, 2, 2], [1.0; 3], VoxelData::F32(v))
        };
        let e = f(-3e38, 3e38).unwrap_err().to_string();
        assert!(e.contains("overflows"), "{e}");
        let e = f(0.0, 1e-39).unwrap_err().to_string();
        assert!(e.contains("normal"), "{e}");
        assert!(f(-1.7e38, 1.7e38).is_ok());
        assert!(
            f(16_777_216.0, 16_777_216.0).is_ok(),
            "a constant volume is fine"
        );
        assert!(f(1e-39, 1e-39).is_ok(), "a constant volume is fine");
        for s in [1e18f32, 1e-30, 1e-13] {
            let e = Volume::new([2, 2, 2], [s, 1.0, 1.0], VoxelData::U8(vec![0; 8]));
            let e = e.unwrap_err().to_string();
            assert!(e.contains("spacing.x") && e.contains("rescale"), "{s}: {e}");
        }
        assert!(Volume::new([2, 2, 2], [1e-9; 3], VoxelData::U8(vec![0; 8])).is_ok());
        assert!(Volume::new([2, 2, 2], [1e9; 3], VoxelData::U8(vec![0; 8])).is_ok());
    }

    #[test]
    fn trilinear_hits_samples_and_midpoints() {
        let data: Vec<u8> = (0..27).collect();
        let v = Volume::new([3, 3, 3], [1.0; 3], VoxelData::U8(data)).unwrap();
        assert_eq!(v.trilinear([2.0, 1.0, 1.0]), v.value(2, 1, 1));
        assert_eq!(v.trilinear([2.0, 2.0, 2.0]), 26.0);
        let mid = v.trilinear([0.5, 0.5, 0.5]);
        let mean = (0..8)
            .map(|c| v.value(c & 1, (c >> 1) & 1, c >> 2))
            .sum::<f32>()
            / 8.0;
        assert!((mid - mean).abs() < 1e-5);
        assert_eq!(v.range(), (0.0, 26.0));
    }

    #[test]
    fn texels_of_a_box() {
        let data: Vec<u16> = (0..27).map(|x| x * 1000).collect();
        let v = Volume::new([3, 3, 3], [1.0; 3], VoxelData::U16(data)).unwrap();
        let mut out = vec![0u8; 2 * 2 * 2 * 2];
        v.write_texels([1, 1, 1], [2, 2, 2], &mut out);
        let first = u16::from_le_bytes([out[0], out[1]]);
        assert_eq!(first as f32, v.value(1, 1, 1));
        let last = u16::from_le_bytes([out[14], out[15]]);
        assert_eq!(last as f32, v.value(2, 2, 2));
    }
}
