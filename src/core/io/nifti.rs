//! NIfTI-1 (`.nii`, `.nii.gz`, and `.hdr`/`.img` pairs) with the header parsed by the
//! `nifti` crate, and NIfTI-2 (540-byte header) parsed here. The samples are streamed
//! from the (possibly gzip-compressed) file into one buffer by our own decoder, so the
//! volume is never held twice. `scl_slope`/`scl_inter` are applied (→ f32);
//! 4-D and higher files give their first 3-D volume with a note. The world affine
//! (RAS+, SPEC §13) is the sform when `sform_code > 0`, else the qform (quaternion)
//! when `qform_code > 0`, else `|pixdim[1..=3]|` on the diagonal.

use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use super::decode::{self, Endian, SampleType};
use super::{Loaded, volume_axes};
use crate::core::error::{Error, Result};
use crate::core::volume::Volume;

/// What we use of a NIfTI-1 or NIfTI-2 header.
#[derive(Clone, Debug, PartialEq)]
pub struct NiftiInfo {
    /// 1 or 2.
    pub version: u8,
    pub ty: SampleType,
    /// `dim[1..=dim[0]]`.
    pub sizes: Vec<usize>,
    pub pixdim: [f64; 3],
    pub vox_offset: u64,
    pub slope: f64,
    pub inter: f64,
    pub endian: Endian,
    /// True for `ni1`/`ni2` (data in a separate `.img`).
    pub pair: bool,
    /// The orientation fields.
    pub orient: Orientation,
}

/// The NIfTI orientation fields (qform and sform), in f64.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Orientation {
    pub qform_code: i32,
    pub sform_code: i32,
    /// `quatern_b`, `quatern_c`, `quatern_d`.
    pub quatern: [f64; 3],
    /// `qoffset_x`, `qoffset_y`, `qoffset_z`.
    pub qoffset: [f64; 3],
    /// `pixdim[0]`: −1 flips the third axis of the qform.
    pub qfac: f64,
    /// `srow_x`, `srow_y`, `srow_z`.
    pub srow: [[f64; 4]; 3],
}

impl Orientation {
    /// The world affine and which field gave it: sform (`sform_code > 0`), else qform
    /// (`qform_code > 0`), else the diagonal of `spacing`.
    pub fn affine(&self, spacing: [f32; 3]) -> (glam::DMat4, &'static str) {
        use crate::core::world;
        if self.sform_code > 0 {
            let r = self.srow;
            let cols = [0, 1, 2].map(|c| [r[0][c], r[1][c], r[2][c]]);
            (
                world::from_columns(cols, [r[0][3], r[1][3], r[2][3]]),
                "sform",
            )
        } else if self.qform_code > 0 {
            let pix = spacing.map(|s| s as f64);
            (
                world::from_nifti_quaternion(self.quatern, self.qoffset, pix, self.qfac),
                "qform",
            )
        } else {
            (world::spacing_diagonal(spacing), "pixdim")
        }
    }
}

/// True when `head` (the first bytes of a file, uncompressed) is a NIfTI header.
pub fn looks_like_nifti(head: &[u8]) -> bool {
    if head.len() >= 348 && (&head[344..348] == b"n+1\0" || &head[344..348] == b"ni1\0") {
        return true;
    }
    head.len() >= 12 && (&head[4..8] == b"n+2\0" || &head[4..8] == b"ni2\0")
}

fn sample_type(path: &Path, code: i32) -> Result<SampleType> {
    Ok(match code {
        2 => SampleType::U8,
        4 => SampleType::I16,
        8 => SampleType::I32,
        16 => SampleType::F32,
        64 => SampleType::F64,
        256 => SampleType::I8,
        512 => SampleType::U16,
        768 => SampleType::U32,
        other => {
            let name = match other {
                32 | 1792 | 2048 => "complex",
                128 | 2304 => "RGB(A)",
                1024 | 1280 => "64-bit integer",
                1536 => "128-bit float",
                _ => "unknown",
            };
            return Err(Error::format(
                path,
                "datatype",
                format!(
                    "{other} ({name}) is not supported; expected uint8, int8, uint16, int16, \
                     uint32, int32, float32 or float64"
                ),
            ));
        }
    })
}

/// Parses a NIfTI-1 header (348 bytes, via the `nifti` crate) or a NIfTI-2 header
/// (540 bytes, by hand) from `bytes`. Returns the info and the header length.
pub fn parse_header(path: &Path, bytes: &[u8]) -> Result<(NiftiInfo, usize)> {
    if bytes.len() >= 12 && (&bytes[4..8] == b"n+2\0" || &bytes[4..8] == b"ni2\0") {
        return parse_header_2(path, bytes).map(|i| (i, 540));
    }
    if bytes.len() < 348 {
        return Err(Error::format(
            path,
            "header",
            format!(
                "{} bytes; a NIfTI-1 header needs 348 (file truncated or not NIfTI)",
                bytes.len()
            ),
        ));
    }
    let h = ::nifti::NiftiHeader::from_reader(&bytes[..348]).map_err(|e| {
        Error::format(
            path,
            "header",
            format!("{e}; expected a NIfTI-1 header (magic n+1 or ni1)"),
        )
    })?;
    let n = h.dim[0] as usize;
    if !(1..=7).contains(&n) {
        return Err(Error::format(
            path,
            "dim[0]",
            format!("{n}; expected 1..=7"),
        ));
    }
    let sizes = h.dim[1..=n]
        .iter()
        .map(|&d| d as i16 as i64)
        .collect::<Vec<_>>();
    let sizes = check_sizes(path, &sizes)?;
    let endian = if h.endianness == ::nifti::Endianness::Big {
        Endian::Big
    } else {
        Endian::Little
    };
    Ok((
        NiftiInfo {
            version: 1,
            ty: sample_type(path, h.datatype as i32)?,
            sizes,
            pixdim: [h.pixdim[1] as f64, h.pixdim[2] as f64, h.pixdim[3] as f64],
            vox_offset: if h.vox_offset.is_finite() && h.vox_offset >= 0.0 {
                h.vox_offset as u64
            } else {
                return Err(Error::format(
                    path,
                    "vox_offset",
                    format!("{}; expected a byte offset >= 0", h.vox_offset),
                ));
            },
            slope: h.scl_slope as f64,
            inter: h.scl_inter as f64,
            endian,
            pair: &h.magic == b"ni1\0",
            orient: Orientation {
                qform_code: h.qform_code as i32,
                sform_code: h.sform_code as i32,
                quatern: [h.quatern_b, h.quatern_c, h.quatern_d].map(|x| x as f64),
                qoffset: [h.quatern_x, h.quatern_y, h.quatern_z].map(|x| x as f64),
                qfac: h.pixdim[0] as f64,
                srow: [h.srow_x, h.srow_y, h.srow_z].map(|r| r.map(|x| x as f64)),
            },
        },
        348,
    ))
}

fn check_sizes(path: &Path, sizes: &[i64]) -> Result<Vec<usize>> {
    sizes
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            usize::try_from(d).ok().filter(|&d| d > 0).ok_or_else(|| {
                Error::format(
                    path,
                    format!("dim[{}]", i + 1),
                    format!("{d}; expected a positive size"),
                )
            })
        })
        .collect()
}

fn parse_header_2(path: &Path, b: &[u8]) -> Result<NiftiInfo> {
    if b.len() < 540 {
        return Err(Error::format(
            path,
            "header",
            format!(
                "{} bytes; a NIfTI-2 header needs 540 (file truncated)",
                b.len()
            ),
        ));
    }
    let le = i32::from_le_bytes([b[0], b[1], b[2], b[3]]) == 540;
    let be = i32::from_be_bytes([b[0], b[1], b[2], b[3]]) == 540;
    if !le && !be {
        return Err(Error::format(
            path,
            "sizeof_hdr",
            "not 540 in either byte order; not a NIfTI-2 header",
        ));
    }
    let arr = |o: usize, n: usize| -> [u8; 8] {
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(&b[o..o + n]);
        if !le {
            a[..n].reverse();
        }
        a
    };
    let i16_at = |o| {
        let a = arr(o, 2);
        i16::from_le_bytes([a[0], a[1]])
    };
    let i64_at = |o| i64::from_le_bytes(arr(o, 8));
    let f64_at = |o| f64::from_le_bytes(arr(o, 8));
    let i32_at = |o| {
        let a = arr(o, 4);
        i32::from_le_bytes([a[0], a[1], a[2], a[3]])
    };
    let datatype = i16_at(12) as i32;
    let n = i64_at(16);
    if !(1..=7).contains(&n) {
        return Err(Error::format(
            path,
            "dim[0]",
            format!("{n}; expected 1..=7"),
        ));
    }
    let sizes: Vec<i64> = (1..=n as usize).map(|i| i64_at(16 + 8 * i)).collect();
    let vox = i64_at(168);
    Ok(NiftiInfo {
        version: 2,
        ty: sample_type(path, datatype)?,
        sizes: check_sizes(path, &sizes)?,
        pixdim: [f64_at(112), f64_at(120), f64_at(128)],
        vox_offset: u64::try_from(vox)
            .map_err(|_| Error::format(path, "vox_offset", format!("{vox}; expected >= 0")))?,
        slope: f64_at(176),
        inter: f64_at(184),
        endian: if le { Endian::Little } else { Endian::Big },
        pair: &b[4..8] == b"ni2\0",
        // NIfTI-2 offsets: qform_code 344, sform_code 348, quatern_b..d 352, qoffset
        // 376, srow_x/y/z 400/432/464, pixdim[0] 104.
        orient: Orientation {
            qform_code: i32_at(344),
            sform_code: i32_at(348),
            quatern: [352, 360, 368].map(f64_at),
            qoffset: [376, 384, 392].map(f64_at),
            qfac: f64_at(104),
            srow: [400, 432, 464].map(|o| [0, 1, 2, 3].map(|i| f64_at(o + 8 * i))),
        },
    })
}

/// The file's stream (through gzip when compressed) and, when uncompressed, its
/// length (so that a header's promise is checked before allocating).
fn open_with_len(path: &Path) -> Result<(Box<dyn Read>, Option<u64>)> {
    let f = super::open_file(path)?;
    let len = f.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut r = BufReader::with_capacity(1 << 16, f);
    let gz = {
        use std::io::BufRead;
        let head = r.fill_buf().map_err(|e| Error::io(path, e))?;
        head.starts_with(&[0x1f, 0x8b])
    };
    Ok(if gz {
        (Box::new(flate2::bufread::MultiGzDecoder::new(r)), None)
    } else {
        (Box::new(r), Some(len))
    })
}

fn open(path: &Path) -> Result<Box<dyn Read>> {
    open_with_len(path).map(|(r, _)| r)
}

fn read_up_to(r: &mut impl Read, n: usize, path: &Path) -> Result<Vec<u8>> {
    let mut buf = Vec::with_capacity(n);
    r.take(n as u64)
        .read_to_end(&mut buf)
        .map_err(|e| Error::format(path, "header", format!("reading failed: {e}")))?;
    Ok(buf)
}

/// The `.img` (or `.img.gz`) beside a `.hdr`.
fn image_file(path: &Path) -> PathBuf {
    let s = path.to_string_lossy();
    let base = s
        .strip_suffix(".gz")
        .unwrap_or(&s)
        .trim_end_matches(".hdr")
        .to_string();
    let plain = PathBuf::from(format!("{base}.img"));
    if plain.exists() {
        plain
    } else {
        PathBuf::from(format!("{base}.img.gz"))
    }
}

/// Reads a NIfTI-1 or NIfTI-2 file.
pub fn read(path: &Path) -> Result<Loaded> {
    let mut r = open(path)?;
    let mut head = read_up_to(&mut r, 348, path)?;
    if head.is_empty() {
        return Err(Error::format(
            path,
            "header",
            "the file is empty; expected a NIfTI header",
        ));
    }
    if head.len() >= 8 && (&head[4..8] == b"n+2\0" || &head[4..8] == b"ni2\0") {
        head.extend(read_up_to(&mut r, 540 - 348, path)?);
    }
    let (info, hlen) = parse_header(path, &head)?;
    let mut notes = Vec::new();
    if info.version == 2 {
        notes.push("NIfTI-2 header".into());
    }
    let (dims, _) = volume_axes(path, "dim", &info.sizes, &mut notes)?;
    let spacing = info.pixdim.map(|p| {
        let p = p.abs();
        if p.is_finite() && p > 0.0 {
            p as f32
        } else {
            0.0
        }
    });
    let spacing = if spacing.contains(&0.0) {
        notes.push(format!(
            "pixdim {:?} has a zero or invalid spacing: 1.0 used on that axis",
            info.pixdim
        ));
        spacing.map(|s| if s > 0.0 { s } else { 1.0 })
    } else {
        spacing
    };
    drop(r);
    let (data_path, skip) = if info.pair {
        (image_file(path), info.vox_offset)
    } else {
        // The stream is reopened from the start: skip the header too.
        if info.vox_offset < hlen as u64 {
            return Err(Error::format(
                path,
                "vox_offset",
                format!(
                    "{}; expected >= {hlen} (the header length)",
                    info.vox_offset
                ),
            ));
        }
        (path.to_path_buf(), info.vox_offset)
    };
    // An uncompressed file must hold the samples before they are allocated (a header
    // claiming 17 GB is refused here, not after allocating).
    let (_, data_len) = open_with_len(&data_path)?;
    if let Some(len) = data_len {
        let samples = crate::core::volume::validate_dims(dims)
            .map_err(|e| Error::format(path, "dim", e.to_string()))?;
        let need = samples.saturating_mul(info.ty.size() as u64);
        let have = len.saturating_sub(skip);
        if have < need {
            return Err(Error::format(
                &data_path,
                "data",
                format!(
                    "file is {len} bytes: {have} bytes of data after vox_offset {skip}, but \
                     the header's dims and datatype need {need} bytes (file truncated)"
                ),
            ));
        }
    }
    let count = decode::check_size(path, dims, info.ty)?;
    let mut open_data = || -> Result<Box<dyn Read>> {
        let mut data = open(&data_path)?;
        let skipped = std::io::copy(&mut (&mut data).take(skip), &mut std::io::sink())
            .map_err(|e| Error::format(&data_path, "data", format!("reading failed: {e}")))?;
        if skipped < skip {
            return Err(Error::format(
                &data_path,
                "vox_offset",
                format!("the file ends before the data offset {}", info.vox_offset),
            ));
        }
        Ok(data)
    };
    let mut data = decode::read_stored(
        &mut open_data,
        decode::Layout {
            ty: info.ty,
            count,
            endian: info.endian,
        },
        &data_path,
        "the data",
        false,
        &mut notes,
    )?;
    // NIfTI: scl_slope 0 means "no scaling". A slope or intercept that is not a
    // finite f32 cannot be applied: skipped, but never silently.
    let (slope, inter) = (info.slope as f32, info.inter as f32);
    if slope != 0.0 && !(slope.is_finite() && inter.is_finite()) {
        notes.push(format!(
            "scl_slope {} / scl_inter {} is not a finite f32: scaling skipped, values in \
             stored units",
            info.slope, info.inter
        ));
    } else if slope != 0.0 && (slope != 1.0 || inter != 0.0) {
        data = decode::apply_scale(data, slope, inter, &mut notes);
    }
    let mut vol =
        Volume::new(dims, spacing, data).map_err(|e| Error::format(path, "data", e.to_string()))?;
    let (m, source) = info.orient.affine(spacing);
    match vol.set_world_from_voxel(m) {
        // The sform and qform give RAS+ coordinates by definition (nifti1.h); pixdim
        // alone names no space.
        Ok(()) if source != "pixdim" => {
            vol.set_anatomical_space(Some(crate::core::anatomy::AnatomicalSpace::RAS))
        }
        Ok(()) => {}
        // A broken orientation must not make the data unreadable: fall back to
        // pixdim, never silently.
        Err(e) => notes.push(format!("{source} ignored ({e}): pixdim spacing used")),
    }
    Ok((vol, notes))
}
