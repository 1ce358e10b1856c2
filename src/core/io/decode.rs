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
//! range is the file's range. Every conversion is returned as a note. Non-finite floats
//! (NaN, ±Inf) are replaced by the smallest finite sample (0 when there is none), also
//! with a note. NIfTI's `scl_slope`/`scl_inter` turn any type into `f32`.

use std::io::Read;
use std::path::Path;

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

/// Bytes of memory available to a load: `MemAvailable` from `/proc/meminfo`, or
/// `SPARSEVOL_MAX_BYTES` when set (tests, or machines without `/proc`), or 16 GiB.
pub fn memory_limit() -> u64 {
    if let Some(v) = std::env::var("SPARSEVOL_MAX_BYTES")
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok())
    {
        return v;
    }
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("MemAvailable:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<u64>().ok())
                .map(|kb| kb * 1024)
        })
        .unwrap_or(16 << 30)
}

/// Checks `dims` (at least 2 samples per axis, at most `MAX_SAMPLES`) and that the
/// samples fit in memory, before anything is allocated. Returns the sample count.
pub fn check_size(path: &Path, dims: [usize; 3], ty: SampleType) -> Result<usize> {
    let count = validate_dims(dims).map_err(|e| Error::format(path, "dims", e.to_string()))?;
    // Peak: the file's samples plus, for converting types, the stored copy.
    let peak = count.saturating_mul(peak_bytes_per_sample(ty));
    let limit = memory_limit();
    if peak > limit {
        return Err(Error::format(
            path,
            "dims",
            format!(
                "{}x{}x{} {ty} samples need {} MiB of memory to load, more than the {} MiB \
                 available (MemAvailable or SPARSEVOL_MAX_BYTES); refusing before allocating",
                dims[0],
                dims[1],
                dims[2],
                peak >> 20,
                limit >> 20
            ),
        ));
    }
    usize::try_from(count).map_err(|_| {
        Error::format(
            path,
            "dims",
            "sample count does not fit this machine's usize",
        )
    })
}

fn peak_bytes_per_sample(ty: SampleType) -> u64 {
    match ty {
        SampleType::U8 | SampleType::U16 | SampleType::F32 => ty.size() as u64,
        // i32 → f32 converts in place; the other conversions need a second buffer.
        SampleType::I32 => 4,
        _ => (ty.size() + ty.stored_size()) as u64,
    }
}

/// Fills `buf` from `r`, returning how many bytes were read before the end of data.
fn fill(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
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
    let mut v = vec![T::default(); count];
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
pub fn expect_end(r: &mut impl Read, path: &Path, what: &str) -> Result<()> {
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

/// Replaces NaN and ±Inf (including f64 values beyond the f32 range) by the smallest
/// finite sample, or 0 when no sample is finite; adds a note when any were found.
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
    } else {
        (0.0, "0 (no sample is finite)")
    };
    for x in v.iter_mut() {
        if !x.is_finite() {
            *x = fill_value;
        }
    }
    notes.push(format!(
        "{} non-finite samples (NaN: {nan}, +Inf: {pinf}, -Inf: {ninf}) replaced by {fill_value}, {which}",
        nan + pinf + ninf
    ));
}

/// Applies `value · slope + inter` (NIfTI's `scl_slope`, `scl_inter`), giving f32.
pub fn apply_scale(data: VoxelData, slope: f32, inter: f32, notes: &mut Vec<String>) -> VoxelData {
    notes.push(format!(
        "scl_slope {slope}, scl_inter {inter} applied: stored as f32 in scaled units"
    ));
    let mut out: Vec<f32> = match data {
        VoxelData::U8(v) => v.into_iter().map(|x| x as f32 * slope + inter).collect(),
        VoxelData::U16(v) => v.into_iter().map(|x| x as f32 * slope + inter).collect(),
        VoxelData::F32(mut v) => {
            for x in v.iter_mut() {
                *x = *x * slope + inter;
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
        assert_eq!(v, vec![2.0, -1.0, -1.0, -1.0, -1.0]);
        assert!(notes[0].contains("NaN: 1, +Inf: 1, -Inf: 1"), "{notes:?}");
        let mut v = vec![f32::NAN; 3];
        replace_non_finite(&mut v, &mut notes);
        assert_eq!(v, vec![0.0; 3]);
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
