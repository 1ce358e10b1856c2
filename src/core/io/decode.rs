//! Sample decoding shared by every reader: the file's own voxel types, byte order,
//! streaming the samples straight into their final buffer, the memory check made
//! before anything is allocated, and the mapping of file types to our storage types.
//!
//! # Type mapping
//!
//! Our storage types are `u8`, `u16` and `f32`. A file's samples are read in their own
//! type (one buffer, filled in place from the file or the decompressor) and then mapped:
//!
//! | file type | stored as | when |
//! |---|---|---|
//! | `u8`, `u16`, `f32` | itself | always (no copy) |
//! | `i8` | `u8` | all samples ≥ 0 (no copy) |
//! | `i16` | `u16` | all samples ≥ 0 (no copy) |
//! | `u32`, `i32` | `u16` | all samples in `0..=65535` |
//! | `i8`, `i16`, `u32`, `i32` | `f32` | otherwise (exact up to ±2^24) |
//! | `f64` | `f32` | always (rounded to nearest) |
//!
//! Values are never rescaled: a sample keeps its value in data units, so the data
//! range is the file's range. Every conversion is returned as a note. NaN is replaced
//! by the smallest finite sample (0 when there is none); ±Inf and values beyond the f32
//! range are clamped to ±`f32::MAX`, also with a note. NIfTI's `scl_slope`/`scl_inter` turn any type into `f32`.

use std::io::Read;
use std::path::Path;

use crate::core::budget;
use crate::core::error::{Error, Result};
use crate::core::volume::{VoxelData, validate_dims};

/// A sample type as a file declares it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampleType {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    F32,
    F64,
}

impl SampleType {
    /// Bytes per sample in the file.
    pub fn size(self) -> usize {
        match self {
            SampleType::U8 | SampleType::I8 => 1,
            SampleType::U16 | SampleType::I16 => 2,
            SampleType::U32 | SampleType::I32 | SampleType::F32 => 4,
            SampleType::F64 => 8,
        }
    }

    /// Bytes per sample once stored (the worst case of the mapping in the module doc).
    pub fn stored_size(self) -> usize {
        match self {
            SampleType::U8 => 1,
            SampleType::U16 => 2,
            _ => 4,
        }
    }
}

impl std::fmt::Display for SampleType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            SampleType::U8 => "u8",
            SampleType::I8 => "i8",
            SampleType::U16 => "u16",
            SampleType::I16 => "i16",
            SampleType::U32 => "u32",
            SampleType::I32 => "i32",
            SampleType::F32 => "f32",
            SampleType::F64 => "f64",
        })
    }
}

/// Byte order of multi-byte samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Endian {
    Little,
    Big,
}

/// Samples in the file's own type, before mapping to storage.
#[derive(Debug)]
pub enum Samples {
    U8(Vec<u8>),
    I8(Vec<i8>),
    U16(Vec<u16>),
    I16(Vec<i16>),
    U32(Vec<u32>),
    I32(Vec<i32>),
    F32(Vec<f32>),
    F64(Vec<f64>),
}

/// Bytes of memory available to a load: the smallest of `MemAvailable`, the cgroup
/// limit, `RLIMIT_AS` and `SPARSEVOL_MAX_BYTES` (see [`budget::available`]).
pub fn memory_limit() -> u64 {
    budget::available().bytes
}

/// Checks `dims` (at least 2 samples per axis, at most `MAX_SAMPLES`) and that the
/// samples fit in memory, before anything is allocated. Returns the sample count.
pub fn check_size(path: &Path, dims: [usize; 3], ty: SampleType) -> Result<usize> {
    let count = validate_dims(dims).map_err(|e| Error::format(path, "dims", e.to_string()))?;
    // Peak: one copy of the stored samples (see `read_stored`).
    let peak = count.saturating_mul(peak_bytes_per_sample(ty));
    // Plus what the caller will allocate for this volume afterwards (pyramid, tags,
    // atlas: `budget::with_plan`), so that it is refused before reading the samples.
    let plan = budget::planned(dims);
    let what = if plan.parts.is_empty() {
        format!("loading {}x{}x{} {ty} samples", dims[0], dims[1], dims[2])
    } else {
        format!(
            "loading and preparing {}x{}x{} {ty} samples",
            dims[0], dims[1], dims[2]
        )
    };
    budget::Estimate::default()
        .with("samples", peak)
        .and(plan)
        .check(&what)
        .map_err(|e| Error::format(path, "dims", e.to_string()))?;
    usize::try_from(count).map_err(|_| {
        Error::format(
            path,
            "dims",
            "sample count does not fit this machine's usize",
        )
    })
}

fn peak_bytes_per_sample(ty: SampleType) -> u64 {
    // Storage types are read in place; the others stream into their stored type
    // (worst case f32).
    ty.stored_size() as u64
}

/// Fills `buf` from `r`, returning how many bytes were read before the end of data.
fn fill<R: Read + ?Sized>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut done = 0;
    while done < buf.len() {
        match r.read(&mut buf[done..]) {
            Ok(0) => break,
            Ok(n) => done += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(done)
}

fn read_into<T: bytemuck::Pod + Default>(
    r: &mut impl Read,
    count: usize,
    path: &Path,
    what: &str,
) -> Result<Vec<T>> {
    let mut v = budget::try_vec(count, T::default(), "the samples")
        .map_err(|e| Error::format(path, "data", e.to_string()))?;
    let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut v);
    let want = bytes.len();
    let got = fill(r, bytes)
        .map_err(|e| Error::format(path, "data", format!("reading {what} failed: {e}")))?;
    if got < want {
        return Err(Error::format(
            path,
            "data",
            format!("truncated: {what} ended after {got} of the {want} bytes the header promises"),
        ));
    }
    Ok(v)
}

/// Reads exactly `count` samples of `ty` in byte order `endian` from `r` into one
/// buffer (no intermediate copies). A short read is a "truncated" error naming `what`
/// (e.g. "the gzip stream"). Call [`check_size`] first.
pub fn read_samples(
    r: &mut impl Read,
    ty: SampleType,
    count: usize,
    endian: Endian,
    path: &Path,
    what: &str,
) -> Result<Samples> {
    let swap = (endian == Endian::Big) != cfg!(target_endian = "big");
    macro_rules! rd {
        ($var:ident, $t:ty) => {{
            let mut v: Vec<$t> = read_into(r, count, path, what)?;
            if swap {
                for x in v.iter_mut() {
                    *x = <$t>::from_bits(x.to_bits().swap_bytes());
                }
            }
            Samples::$var(v)
        }};
    }
    macro_rules! rdi {
        ($var:ident, $t:ty) => {{
            let mut v: Vec<$t> = read_into(r, count, path, what)?;
            if swap {
                for x in v.iter_mut() {
                    *x = x.swap_bytes();
                }
            }
            Samples::$var(v)
        }};
    }
    Ok(match ty {
        SampleType::U8 => Samples::U8(read_into(r, count, path, what)?),
        SampleType::I8 => Samples::I8(read_into(r, count, path, what)?),
        SampleType::U16 => rdi!(U16, u16),
        SampleType::I16 => rdi!(I16, i16),
        SampleType::U32 => rdi!(U32, u32),
        SampleType::I32 => rdi!(I32, i32),
        SampleType::F32 => rd!(F32, f32),
        SampleType::F64 => rd!(F64, f64),
    })
}

/// Fails when `r` still has data after the samples (the header promises fewer bytes
/// than the file holds).
pub fn expect_end<R: Read + ?Sized>(r: &mut R, path: &Path, what: &str) -> Result<()> {
    let mut probe = [0u8; 1];
    match fill(r, &mut probe) {
        Ok(0) => Ok(()),
        Ok(_) => Err(Error::format(
            path,
            "data",
            format!("{what} holds more data than the header's dims and type describe"),
        )),
        Err(e) => Err(Error::format(
            path,
            "data",
            format!("reading {what} failed: {e}"),
        )),
    }
}

/// Checks that a file region starting at `offset` holds exactly `need` bytes.
pub fn check_file_len(path: &Path, file_len: u64, offset: u64, need: u64) -> Result<()> {
    let have = file_len.saturating_sub(offset);
    if have != need {
        return Err(Error::format(
            path,
            "data",
            format!(
                "{} bytes of data after offset {offset}, but the header's dims and type need \
                 {need} bytes ({})",
                have,
                if have < need {
                    "file truncated"
                } else {
                    "file too long"
                }
            ),
        ));
    }
    Ok(())
}

/// A reader factory: each call opens the samples anew, positioned at the first one.
pub type Opener<'a> = dyn FnMut() -> Result<Box<dyn Read>> + 'a;

/// How the samples lie in a stream: type, how many, byte order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub ty: SampleType,
    pub count: usize,
    pub endian: Endian,
}

/// Samples per chunk of the streaming converter.
const CHUNK: usize = 1 << 16;

/// True when `ty` is stored as it is (no conversion, read in place).
pub fn is_storage_type(ty: SampleType) -> bool {
    matches!(ty, SampleType::U8 | SampleType::U16 | SampleType::F32)
}

/// Reads `count` samples and maps them to storage with peak memory near one copy of
/// the *stored* volume: storage types are read in place ([`read_samples`]); other types
/// are streamed twice through `open`, once to find their range (and check the length),
/// once to convert chunk by chunk into the final buffer. `check_end`: fail when the
/// stream holds more than `count` samples.
pub fn read_stored(
    open: &mut Opener<'_>,
    layout: Layout,
    path: &Path,
    what: &str,
    check_end: bool,
    notes: &mut Vec<String>,
) -> Result<VoxelData> {
    let Layout { ty, count, endian } = layout;
    if is_storage_type(ty) {
        let mut r = open()?;
        let s = read_samples(&mut r, ty, count, endian, path, what)?;
        if check_end {
            expect_end(&mut r, path, what)?;
        }
        return Ok(to_storage(s, notes));
    }
    let swap = (endian == Endian::Big) != cfg!(target_endian = "big");
    // Pass 1: range.
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    {
        let mut r = open()?;
        stream(&mut r, ty, count, swap, path, what, |chunk| {
            for &x in chunk.iter().filter(|x| x.is_finite()) {
                if x < lo {
                    lo = x;
                }
                if x > hi {
                    hi = x;
                }
            }
        })?;
        if check_end {
            expect_end(&mut r, path, what)?;
        }
    }
    let to_u16 = match ty {
        SampleType::I8 | SampleType::I16 => lo >= 0.0,
        SampleType::U32 | SampleType::I32 => lo >= 0.0 && hi <= u16::MAX as f64,
        _ => false,
    };
    let mut r = open()?;
    if ty == SampleType::I8 && to_u16 {
        notes.push("i8 samples are all >= 0: stored as u8 (values unchanged)".into());
        let mut out: Vec<u8> = budget::try_with_capacity(count, "the samples")
            .map_err(|e| Error::format(path, "data", e.to_string()))?;
        stream(&mut r, ty, count, swap, path, what, |c| {
            out.extend(c.iter().map(|&x| x as u8))
        })?;
        return Ok(VoxelData::U8(out));
    }
    if to_u16 {
        notes.push(format!(
            "{ty} samples lie in {lo}..={hi}: stored as u16 (values unchanged)"
        ));
        let mut out: Vec<u16> = budget::try_with_capacity(count, "the samples")
            .map_err(|e| Error::format(path, "data", e.to_string()))?;
        stream(&mut r, ty, count, swap, path, what, |c| {
            out.extend(c.iter().map(|&x| x as u16))
        })?;
        return Ok(VoxelData::U16(out));
    }
    let exact = match ty {
        SampleType::F64 => "rounded to nearest",
        _ if lo.abs().max(hi.abs()) > (1u64 << 24) as f64 => "values beyond ±2^24 rounded",
        _ => "values unchanged",
    };
    notes.push(format!(
        "{ty} samples (range {lo}..={hi}) stored as f32 ({exact})"
    ));
    let mut out: Vec<f32> = budget::try_with_capacity(count, "the samples")
        .map_err(|e| Error::format(path, "data", e.to_string()))?;
    stream(&mut r, ty, count, swap, path, what, |c| {
        out.extend(c.iter().map(|&x| x as f32))
    })?;
    replace_non_finite(&mut out, notes);
    Ok(VoxelData::F32(out))
}

/// Decodes `count` samples of a converting type chunk by chunk, handing each chunk
/// to `f` as f64 (exact for every integer type we read and for f64).
fn stream(
    r: &mut dyn Read,
    ty: SampleType,
    count: usize,
    swap: bool,
    path: &Path,
    what: &str,
    mut f: impl FnMut(&[f64]),
) -> Result<()> {
    let size = ty.size();
    let mut bytes = vec![0u8; CHUNK * size];
    let mut vals = vec![0f64; CHUNK];
    let mut done = 0usize;
    while done < count {
        let n = (count - done).min(CHUNK);
        let buf = &mut bytes[..n * size];
        let got = fill(r, buf)
            .map_err(|e| Error::format(path, "data", format!("reading {what} failed: {e}")))?;
        if got < buf.len() {
            return Err(Error::format(
                path,
                "data",
                format!(
                    "truncated: {what} ended after {} of the {} bytes the header promises",
                    done * size + got,
                    count as u64 * size as u64
                ),
            ));
        }
        macro_rules! conv {
            ($t:ty, $n:literal) => {{
                for (v, c) in vals.iter_mut().zip(buf.chunks_exact($n)) {
                    let a: [u8; $n] = c.try_into().unwrap_or([0; $n]);
                    *v = if swap {
                        <$t>::from_be_bytes(a)
                    } else {
                        <$t>::from_le_bytes(a)
                    } as f64;
                }
            }};
        }
        match ty {
            SampleType::I8 => conv!(i8, 1),
            SampleType::U8 => conv!(u8, 1),
            SampleType::I16 => conv!(i16, 2),
            SampleType::U16 => conv!(u16, 2),
            SampleType::I32 => conv!(i32, 4),
            SampleType::U32 => conv!(u32, 4),
            SampleType::F32 => conv!(f32, 4),
            SampleType::F64 => conv!(f64, 8),
        }
        f(&vals[..n]);
        done += n;
    }
    Ok(())
}

/// Maps the file's samples to storage per the module table, replacing non-finite
/// floats; each conversion adds a note.
pub fn to_storage(samples: Samples, notes: &mut Vec<String>) -> VoxelData {
    match samples {
        Samples::U8(v) => VoxelData::U8(v),
        Samples::U16(v) => VoxelData::U16(v),
        Samples::F32(mut v) => {
            replace_non_finite(&mut v, notes);
            VoxelData::F32(v)
        }
        Samples::I8(v) => {
            if v.iter().all(|&x| x >= 0) {
                notes.push("i8 samples are all >= 0: stored as u8 (values unchanged)".into());
                VoxelData::U8(bytemuck::cast_vec(v))
            } else {
                notes.push("i8 samples include negatives: stored as f32 (values unchanged)".into());
                VoxelData::F32(v.into_iter().map(f32::from).collect())
            }
        }
        Samples::I16(v) => {
            if v.iter().all(|&x| x >= 0) {
                notes.push("i16 samples are all >= 0: stored as u16 (values unchanged)".into());
                VoxelData::U16(bytemuck::cast_vec(v))
            } else {
                notes
                    .push("i16 samples include negatives: stored as f32 (values unchanged)".into());
                VoxelData::F32(v.into_iter().map(f32::from).collect())
            }
        }
        Samples::U32(v) => {
            if v.iter().all(|&x| x <= u16::MAX as u32) {
                notes.push("u32 samples fit 0..=65535: stored as u16 (values unchanged)".into());
                VoxelData::U16(v.into_iter().map(|x| x as u16).collect())
            } else {
                let big = v.iter().any(|&x| x > 1 << 24);
                notes.push(format!(
                    "u32 samples exceed 65535: stored as f32 ({})",
                    if big {
                        "values above 2^24 rounded"
                    } else {
                        "values unchanged"
                    }
                ));
                VoxelData::F32(v.into_iter().map(|x| x as f32).collect())
            }
        }
        Samples::I32(mut v) => {
            if v.iter().all(|&x| (0..=u16::MAX as i32).contains(&x)) {
                notes.push("i32 samples fit 0..=65535: stored as u16 (values unchanged)".into());
                VoxelData::U16(v.into_iter().map(|x| x as u16).collect())
            } else {
                let big = v.iter().any(|&x| x.unsigned_abs() > 1 << 24);
                notes.push(format!(
                    "i32 samples do not fit u16: stored as f32 ({})",
                    if big {
                        "values beyond ±2^24 rounded"
                    } else {
                        "values unchanged"
                    }
                ));
                // In place: same size and alignment.
                for x in v.iter_mut() {
                    *x = (*x as f32).to_bits() as i32;
                }
                VoxelData::F32(bytemuck::cast_vec(v))
            }
        }
        Samples::F64(v) => {
            notes.push("f64 samples stored as f32 (rounded to nearest)".into());
            let mut out: Vec<f32> = v.into_iter().map(|x| x as f32).collect();
            replace_non_finite(&mut out, notes);
            VoxelData::F32(out)
        }
    }
}

/// Replaces NaN by the smallest finite sample (0 when no sample is finite) and clamps
/// ±Inf (including f64 values and scaled values beyond the f32 range) to ±`f32::MAX`,
/// the largest finite value of the stored type; adds a note when any were found.
pub fn replace_non_finite(v: &mut [f32], notes: &mut Vec<String>) {
    let (mut nan, mut pinf, mut ninf) = (0u64, 0u64, 0u64);
    let mut min = f32::INFINITY;
    for &x in v.iter() {
        if x.is_nan() {
            nan += 1;
        } else if x == f32::INFINITY {
            pinf += 1;
        } else if x == f32::NEG_INFINITY {
            ninf += 1;
        } else if x < min {
            min = x;
        }
    }
    if nan + pinf + ninf == 0 {
        return;
    }
    let (fill_value, which) = if min.is_finite() {
        (min, "the smallest finite sample")
    } else if pinf + ninf > 0 {
        (
            if ninf > 0 { f32::MIN } else { f32::MAX },
            "the clamped infinities",
        )
    } else {
        (0.0, "0 (no sample is finite)")
    };
    for x in v.iter_mut() {
        if x.is_nan() {
            *x = fill_value;
        } else if x.is_infinite() {
            *x = x.signum() * f32::MAX;
        }
    }
    if pinf + ninf > 0 {
        notes.push(format!(
            "{} samples beyond the f32 range (+: {pinf}, -: {ninf}) clamped to ±{:e}, the \
             largest finite f32",
            pinf + ninf,
            f32::MAX
        ));
    }
    if nan > 0 {
        notes.push(format!(
            "{nan} NaN samples replaced by {fill_value}, {which}"
        ));
    }
}

/// Applies `value · slope + inter` (NIfTI's `scl_slope`, `scl_inter`), giving f32.
/// Computed in f64, so only the result is clamped (see [`replace_non_finite`]).
pub fn apply_scale(data: VoxelData, slope: f32, inter: f32, notes: &mut Vec<String>) -> VoxelData {
    notes.push(format!(
        "scl_slope {slope}, scl_inter {inter} applied: stored as f32 in scaled units"
    ));
    let (s, i) = (slope as f64, inter as f64);
    let f = |x: f64| (x * s + i) as f32;
    let mut out: Vec<f32> = match data {
        VoxelData::U8(v) => v.into_iter().map(|x| f(x as f64)).collect(),
        VoxelData::U16(v) => v.into_iter().map(|x| f(x as f64)).collect(),
        VoxelData::F32(mut v) => {
            for x in v.iter_mut() {
                *x = f(*x as f64);
            }
            v
        }
    };
    replace_non_finite(&mut out, notes);
    VoxelData::F32(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mapping_keeps_values() {
        let mut notes = Vec::new();
        match to_storage(Samples::I16(vec![0, 5, 300]), &mut notes) {
            VoxelData::U16(v) => assert_eq!(v, vec![0, 5, 300]),
            other => panic!("{other:?}"),
        }
        match to_storage(Samples::I16(vec![-3, 5]), &mut notes) {
            VoxelData::F32(v) => assert_eq!(v, vec![-3.0, 5.0]),
            other => panic!("{other:?}"),
        }
        match to_storage(Samples::I32(vec![-70000, 5]), &mut notes) {
            VoxelData::F32(v) => assert_eq!(v, vec![-70000.0, 5.0]),
            other => panic!("{other:?}"),
        }
        match to_storage(Samples::U32(vec![65535, 1]), &mut notes) {
            VoxelData::U16(v) => assert_eq!(v, vec![65535, 1]),
            other => panic!("{other:?}"),
        }
        match to_storage(Samples::I8(vec![-1, 1]), &mut notes) {
            VoxelData::F32(v) => assert_eq!(v, vec![-1.0, 1.0]),
            other => panic!("{other:?}"),
        }
        assert_eq!(notes.len(), 5);
    }

    #[test]
    fn non_finite_become_the_finite_minimum() {
        let mut notes = Vec::new();
        let mut v = vec![2.0, f32::NAN, -1.0, f32::INFINITY, f32::NEG_INFINITY];
        replace_non_finite(&mut v, &mut notes);
        assert_eq!(v, vec![2.0, -1.0, -1.0, f32::MAX, f32::MIN]);
        assert!(notes[0].contains("(+: 1, -: 1) clamped"), "{notes:?}");
        assert!(notes[1].contains("1 NaN samples"), "{notes:?}");
        let mut v = vec![f32::NAN; 3];
        replace_non_finite(&mut v, &mut notes);
        assert_eq!(v, vec![0.0; 3]);
    }

    fn stored(
        bytes: Vec<u8>,
        ty: SampleType,
        count: usize,
        endian: Endian,
    ) -> (VoxelData, Vec<String>) {
        let mut notes = Vec::new();
        let mut open =
            || -> Result<Box<dyn Read>> { Ok(Box::new(std::io::Cursor::new(bytes.clone()))) };
        let d = read_stored(
            &mut open,
            Layout { ty, count, endian },
            Path::new("s"),
            "data",
            true,
            &mut notes,
        )
        .unwrap();
        (d, notes)
    }

    #[test]
    fn streaming_conversion_picks_the_stored_type() {
        match stored(vec![0, 5, 127], SampleType::I8, 3, Endian::Little).0 {
            VoxelData::U8(v) => assert_eq!(v, vec![0, 5, 127]),
            other => panic!("{other:?}"),
        }
        match stored(vec![0xff, 5], SampleType::I8, 2, Endian::Little).0 {
            VoxelData::F32(v) => assert_eq!(v, vec![-1.0, 5.0]),
            other => panic!("{other:?}"),
        }
        let be: Vec<u8> = [70000u32, 3].iter().flat_map(|x| x.to_be_bytes()).collect();
        match stored(be, SampleType::U32, 2, Endian::Big).0 {
            VoxelData::F32(v) => assert_eq!(v, vec![70000.0, 3.0]),
            other => panic!("{other:?}"),
        }
        let le: Vec<u8> = [65535i32, 0].iter().flat_map(|x| x.to_le_bytes()).collect();
        match stored(le, SampleType::I32, 2, Endian::Little).0 {
            VoxelData::U16(v) => assert_eq!(v, vec![65535, 0]),
            other => panic!("{other:?}"),
        }
        let f: Vec<u8> = [2.5f64, f64::NAN, 1e300, -4.0]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let (d, notes) = stored(f, SampleType::F64, 4, Endian::Little);
        match d {
            VoxelData::F32(v) => assert_eq!(v, vec![2.5, -4.0, f32::MAX, -4.0]),
            other => panic!("{other:?}"),
        }
        assert!(
            notes.iter().any(|n| n.contains("(+: 1, -: 0)")),
            "{notes:?}"
        );
        // Length checks: short and long streams.
        let mut notes = Vec::new();
        let mut open =
            || -> Result<Box<dyn Read>> { Ok(Box::new(std::io::Cursor::new(vec![1u8, 0, 2]))) };
        let e = read_stored(
            &mut open,
            Layout {
                ty: SampleType::I16,
                count: 2,
                endian: Endian::Little,
            },
            Path::new("s"),
            "data",
            true,
            &mut notes,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("truncated") && e.contains("3 of the 4"), "{e}");
        let mut open = || -> Result<Box<dyn Read>> {
            Ok(Box::new(std::io::Cursor::new(vec![1u8, 0, 2, 0, 9])))
        };
        let e = read_stored(
            &mut open,
            Layout {
                ty: SampleType::I16,
                count: 2,
                endian: Endian::Little,
            },
            Path::new("s"),
            "data",
            true,
            &mut notes,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("more data"), "{e}");
    }

    #[test]
    fn big_endian_is_swapped() {
        let bytes = [0x01u8, 0x02, 0xff, 0xfe];
        let s = read_samples(
            &mut &bytes[..],
            SampleType::I16,
            2,
            Endian::Big,
            Path::new("x"),
            "data",
        )
        .unwrap();
        match s {
            Samples::I16(v) => assert_eq!(v, vec![0x0102, -2]),
            other => panic!("{other:?}"),
        }
        let e = read_samples(
            &mut &bytes[..3],
            SampleType::I16,
            2,
            Endian::Big,
            Path::new("x"),
            "the file",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("truncated") && e.contains("3 of the 4"), "{e}");
    }
}
