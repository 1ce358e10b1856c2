//! Raw volumes: headerless samples, x fastest, little endian, described by flags;
//! a name ending in `.gz` is read through gzip.

use std::path::Path;

use super::decode::{Endian, SampleType, check_size, expect_end, read_samples, to_storage};
use crate::core::error::{Error, Result};
use crate::core::volume::{Volume, VoxelData, VoxelType, validate_dims, validate_spacing};

/// What a raw file holds.
#[derive(Clone, Copy, Debug)]
pub struct RawDesc {
    pub dims: [usize; 3],
    pub voxel_type: VoxelType,
    pub spacing: [f32; 3],
}

/// Decodes little-endian samples of `voxel_type` from `bytes` (whose length the caller
/// has checked).
pub fn decode_le(bytes: &[u8], voxel_type: VoxelType) -> VoxelData {
    match voxel_type {
        VoxelType::U8 => VoxelData::U8(bytes.to_vec()),
        VoxelType::U16 => VoxelData::U16(
            bytes
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect(),
        ),
        VoxelType::F32 => VoxelData::F32(
            bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
        ),
    }
}

/// Reads a raw file, or a gzip-compressed one when the name ends in `.gz`. An
/// uncompressed file's size must be exactly `dims × type size`; a compressed stream
/// must hold exactly that many bytes. Errors name the file and both sizes. Samples
/// are read straight into the volume's buffer (one copy in memory).
pub fn read_raw(path: &Path, desc: RawDesc) -> Result<Volume> {
    read_raw_with_notes(path, desc).map(|(v, _)| v)
}

/// As [`read_raw`], also returning notes (replaced non-finite floats).
pub fn read_raw_with_notes(path: &Path, desc: RawDesc) -> Result<super::Loaded> {
    let count = validate_dims(desc.dims).map_err(|e| Error::format(path, "dims", e.to_string()))?;
    validate_spacing(desc.spacing).map_err(|e| Error::format(path, "spacing", e.to_string()))?;
    let ty = match desc.voxel_type {
        VoxelType::U8 => SampleType::U8,
        VoxelType::U16 => SampleType::U16,
        VoxelType::F32 => SampleType::F32,
    };
    let expected = count * desc.voxel_type.size() as u64;
    let gz = path
        .file_name()
        .is_some_and(|n| n.to_string_lossy().to_lowercase().ends_with(".gz"));
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(Error::format(
            path,
            "file",
            "is a directory; expected a raw data file",
        ));
    }
    // A pipe or FIFO is streamed once (its length is unknown until the end): the
    // stream must then hold exactly the samples, as a gzip stream must.
    let stream = !meta.is_file();
    if !gz && !stream && meta.len() != expected {
        let d = desc.dims;
        return Err(Error::format(
            path,
            "size",
            format!(
                "file is {} bytes but {}x{}x{} {} samples need {} bytes ({})",
                meta.len(),
                d[0],
                d[1],
                d[2],
                desc.voxel_type,
                expected,
                if meta.len() < expected {
                    "file too short"
                } else {
                    "file too long"
                }
            ),
        ));
    }
    if gz && !stream && meta.len() == 0 {
        return Err(Error::format(
            path,
            "size",
            "the file is empty; expected a gzip stream",
        ));
    }
    let count = check_size(path, desc.dims, ty)?;
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let r = std::io::BufReader::with_capacity(1 << 16, f);
    let mut notes = Vec::new();
    let samples = if gz {
        let mut z = flate2::bufread::MultiGzDecoder::new(r);
        let s = read_samples(&mut z, ty, count, Endian::Little, path, "the gzip stream")?;
        expect_end(&mut z, path, "the gzip stream")?;
        s
    } else {
        let mut r = r;
        let what = if stream { "the stream" } else { "the file" };
        let s = read_samples(&mut r, ty, count, Endian::Little, path, what)?;
        if stream {
            expect_end(&mut r, path, "the stream")?;
        }
        s
    };
    let data = to_storage(samples, &mut notes);
    let v = Volume::new(desc.dims, desc.spacing, data)
        .map_err(|e| Error::format(path, "data", e.to_string()))?;
    Ok((v, notes))
}

/// Parses `X,Y,Z` into three values of `T`.
pub fn parse_triple<T: std::str::FromStr>(s: &str, field: &str) -> Result<[T; 3]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let bad = || {
        Error::invalid(
            field,
            format!("`{s}` is not three comma-separated numbers X,Y,Z"),
        )
    };
    if parts.len() != 3 {
        return Err(bad());
    }
    let mut out = Vec::with_capacity(3);
    for p in parts {
        out.push(p.parse::<T>().map_err(|_| bad())?);
    }
    out.try_into().map_err(|_| bad())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let p = std::env::temp_dir().join(format!("sparsevol-raw-{}-{name}", std::process::id()));
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn reads_u16_and_rejects_wrong_sizes() {
        let vals: Vec<u8> = (0u16..8).flat_map(|v| (v * 300).to_le_bytes()).collect();
        let p = tmp("ok", &vals);
        let desc = RawDesc {
            dims: [2, 2, 2],
            voxel_type: VoxelType::U16,
            spacing: [1.0, 1.0, 2.0],
        };
        let v = read_raw(&p, desc).unwrap();
        assert_eq!(v.value(1, 1, 1), 2100.0);
        let short = tmp("short", &vals[..15]);
        let e = read_raw(&short, desc).unwrap_err().to_string();
        assert!(e.contains("too short") && e.contains("16 bytes"), "{e}");
        let e = read_raw(
            &p,
            RawDesc {
                dims: [0, 2, 2],
                ..desc
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("dims.x"), "{e}");
        let e = read_raw(
            &p,
            RawDesc {
                dims: [100000, 100000, 100000],
                ..desc
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("more than"), "{e}");
        for f in [p, short] {
            std::fs::remove_file(f).ok();
        }
    }

    #[test]
    fn triples() {
        assert_eq!(parse_triple::<usize>("1, 2,3", "dims").unwrap(), [1, 2, 3]);
        assert!(parse_triple::<usize>("1,2", "dims").is_err());
        assert!(parse_triple::<f32>("1,x,3", "spacing").is_err());
    }
}
