//! MetaImage (ITK's MetaIO): `.mha` with `ElementDataFile = LOCAL` (data after the
//! header) or `.mhd` naming a data file. `CompressedData = True` means a zlib stream.
//! `ElementSpacing` (else `ElementSize`), `BinaryDataByteOrderMSB` /
//! `ElementByteOrderMSB`, `HeaderSize` (−1: the data are the last bytes).
//! `ElementNumberOfChannels` 1–4 (interleaved) gives a multi-channel stack
//! ([`super::read_channels`]). Also a writer (`.mha`, data attached).
//!
//! The header parser ([`parse_header`]) is a pure function over text so that it can
//! be fuzzed.

use std::io::{BufReader, Write};
use std::path::Path;

use super::decode::{Endian, SampleType};
use super::{
    ChannelAxis, Compression, DataDesc, Loaded, LoadedChannels, MAX_HEADER, Start, Want,
    header_line, load_described, parse_list, sibling,
};
use crate::core::error::{Error, Result};
use crate::core::volume::{Volume, VoxelData};

/// What a MetaImage header says (the fields we use).
#[derive(Clone, Debug, PartialEq)]
pub struct MetaHeader {
    pub ty: SampleType,
    pub sizes: Vec<usize>,
    pub spacing: Option<Vec<f64>>,
    pub endian: Endian,
    pub compressed: bool,
    /// `None` for `LOCAL` (data follow the header in the same file).
    pub data_file: Option<String>,
    /// −1: the data are the last bytes of the file.
    pub header_size: i64,
    /// `TransformMatrix` (also `Rotation`, `Orientation`): the unit direction of
    /// index axis 0, then 1, then 2 (ITK's order), when present.
    pub transform: Option<Vec<f64>>,
    /// `Offset` (also `Origin`, `Position`), when present.
    pub offset: Option<Vec<f64>>,
    /// `AnatomicalOrientation` (e.g. `RAI`), when present.
    pub anatomical: Option<String>,
    /// `ElementNumberOfChannels` (1 ..= 4; interleaved, channel fastest).
    pub channels: usize,
}

impl MetaHeader {
    /// The world affine (SPEC §13): column a = direction a × `spacing[a]`, translation
    /// `Offset`. None without `TransformMatrix` and `Offset` (spacing diagonal then).
    pub fn affine(&self, spacing: [f32; 3]) -> Option<glam::DMat4> {
        if self.transform.is_none() && self.offset.is_none() {
            return None;
        }
        let t = match &self.transform {
            Some(t) if t.len() == 9 => t.clone(),
            Some(_) => return None,
            None => vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        };
        let cols = [0, 1, 2].map(|a| [0, 1, 2].map(|r| t[3 * a + r] * spacing[a] as f64));
        let o = match &self.offset {
            Some(o) => <[f64; 3]>::try_from(o.as_slice()).ok()?,
            None => [0.0; 3],
        };
        Some(crate::core::world::from_columns(cols, o))
    }
}

/// True when the bytes look like a MetaImage header (`Key = Value` lines with a known
/// first key).
pub fn looks_like_metaimage(head: &[u8]) -> bool {
    let s = String::from_utf8_lossy(head);
    let first = s
        .trim_start()
        .split(['=', '\n'])
        .next()
        .unwrap_or("")
        .trim();
    ["ObjectType", "NDims", "Comment", "ObjectSubType", "DimSize"].contains(&first)
        && s.lines().next().is_some_and(|l| l.contains('='))
}

fn parse_bool(path: &Path, field: &str, v: &str) -> Result<bool> {
    match v.to_ascii_lowercase().as_str() {
        "true" | "1" | "yes" => Ok(true),
        "false" | "0" | "no" => Ok(false),
        other => Err(Error::format(
            path,
            field,
            format!("`{other}`; expected True or False"),
        )),
    }
}

/// Parses a MetaImage header up to and including the `ElementDataFile` line (which
/// must be the last). `path` names the file in errors.
pub fn parse_header(path: &Path, text: &str) -> Result<MetaHeader> {
    let mut ndims: Option<usize> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut ty = None;
    let mut spacing: Option<Vec<f64>> = None;
    let mut size_fallback: Option<Vec<f64>> = None;
    let mut endian = Endian::Little;
    let mut compressed = false;
    let mut channels = 1usize;
    let mut data_file: Option<Option<String>> = None;
    let mut header_size = 0i64;
    let mut transform: Option<Vec<f64>> = None;
    let mut offset: Option<Vec<f64>> = None;
    let mut anatomical: Option<String> = None;
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let Some((key, value)) = line.split_once('=') else {
            return Err(Error::format(
                path,
                "header",
                format!(
                    "line `{}` is not `Key = Value`",
                    line.chars().take(80).collect::<String>()
                ),
            ));
        };
        let (key, value) = (key.trim(), value.trim());
        match key {
            "ObjectType" if !value.eq_ignore_ascii_case("image") => {
                return Err(Error::format(
                    path,
                    "ObjectType",
                    format!("`{value}`; expected Image"),
                ));
            }
            "NDims" => {
                ndims = Some(
                    value
                        .parse()
                        .ok()
                        .filter(|n| (1..=16).contains(n))
                        .ok_or_else(|| {
                            Error::format(path, "NDims", format!("`{value}`; expected 1..=16"))
                        })?,
                )
            }
            "DimSize" => sizes = Some(parse_list(path, "DimSize", value, ndims)?),
            "ElementSpacing" => spacing = Some(parse_list(path, "ElementSpacing", value, ndims)?),
            "TransformMatrix" | "Rotation" | "Orientation" => {
                transform = Some(parse_list(path, key, value, ndims.map(|n| n * n))?)
            }
            "Offset" | "Origin" | "Position" => offset = Some(parse_list(path, key, value, ndims)?),
            "AnatomicalOrientation" => anatomical = Some(value.to_ascii_uppercase()),
            "ElementSize" => size_fallback = Some(parse_list(path, "ElementSize", value, ndims)?),
            "BinaryDataByteOrderMSB" | "ElementByteOrderMSB" | "ByteOrderMSB" => {
                endian = if parse_bool(path, key, value)? {
                    Endian::Big
                } else {
                    Endian::Little
                }
            }
            "CompressedData" => compressed = parse_bool(path, key, value)?,
            "BinaryData" if !parse_bool(path, key, value)? => {
                return Err(Error::format(
                    path,
                    "BinaryData",
                    "False (ASCII data) is not supported; expected True",
                ));
            }
            "ElementNumberOfChannels" => {
                channels = value
                    .parse()
                    .map_err(|_| Error::format(path, key, format!("`{value}` is not a number")))?
            }
            "HeaderSize" => {
                header_size = value
                    .parse()
                    .ok()
                    .filter(|&h: &i64| h >= -1)
                    .ok_or_else(|| {
                        Error::format(
                            path,
                            "HeaderSize",
                            format!("`{value}`; expected -1 or >= 0"),
                        )
                    })?
            }
            "ElementType" => {
                ty = Some(match value {
                    "MET_UCHAR" => SampleType::U8,
                    "MET_CHAR" => SampleType::I8,
                    "MET_USHORT" => SampleType::U16,
                    "MET_SHORT" => SampleType::I16,
                    "MET_UINT" | "MET_ULONG" => SampleType::U32,
                    "MET_INT" | "MET_LONG" => SampleType::I32,
                    "MET_FLOAT" => SampleType::F32,
                    "MET_DOUBLE" => SampleType::F64,
                    other => {
                        return Err(Error::format(
                            path,
                            "ElementType",
                            format!(
                                "unsupported `{other}`; expected MET_UCHAR, MET_CHAR, MET_USHORT, \
                                 MET_SHORT, MET_UINT, MET_INT, MET_FLOAT or MET_DOUBLE"
                            ),
                        ));
                    }
                })
            }
            "ElementDataFile" => {
                if value.eq_ignore_ascii_case("LOCAL") {
                    data_file = Some(None);
                } else if value.starts_with("LIST") || value.contains('%') {
                    return Err(Error::format(
                        path,
                        "ElementDataFile",
                        format!(
                            "`{value}`: multi-file data is not supported; expected LOCAL or one file"
                        ),
                    ));
                } else if value.is_empty() {
                    return Err(Error::format(
                        path,
                        "ElementDataFile",
                        "empty; expected LOCAL or a file name",
                    ));
                } else {
                    data_file = Some(Some(value.to_string()));
                }
                break;
            }
            _ => {}
        }
    }
    if let Some(m) = crate::core::channels::count_problem(channels) {
        return Err(Error::format(path, "ElementNumberOfChannels", m));
    }
    let sizes = sizes
        .ok_or_else(|| Error::format(path, "DimSize", "missing; expected `DimSize = X Y Z`"))?;
    if let Some(n) = ndims
        && sizes.len() != n
    {
        return Err(Error::format(
            path,
            "DimSize",
            format!("{} values for NDims {n}", sizes.len()),
        ));
    }
    let ty =
        ty.ok_or_else(|| Error::format(path, "ElementType", "missing; expected e.g. MET_UCHAR"))?;
    let data_file = data_file.ok_or_else(|| {
        Error::format(
            path,
            "ElementDataFile",
            "missing; expected LOCAL or a file name as the last line",
        )
    })?;
    Ok(MetaHeader {
        ty,
        sizes,
        spacing: spacing.or(size_fallback),
        endian,
        compressed,
        data_file,
        header_size,
        transform,
        offset,
        anatomical,
        channels,
    })
}

/// Reads a MetaImage file (`.mha` or `.mhd`); channel 0 of a multi-channel file,
/// with a note.
pub fn read(path: &Path) -> Result<Loaded> {
    read_as(path, Want::First).map(super::first_channel)
}

/// Reads a MetaImage file with its 1–4 channels (`ElementNumberOfChannels`,
/// interleaved). Both `want`s read every channel (they are interleaved).
pub(crate) fn read_as(path: &Path, _want: Want) -> Result<LoadedChannels> {
    let file = super::open_file(path)?;
    let mut r = BufReader::new(file);
    let mut text = String::new();
    let mut offset = 0u64;
    loop {
        let (n, s) = header_line(&mut r, path)?;
        if n == 0 {
            break;
        }
        offset += n as u64;
        text.push_str(&s);
        if s.trim_start().starts_with("ElementDataFile") {
            break;
        }
        if text.len() > MAX_HEADER {
            return Err(Error::format(
                path,
                "ElementDataFile",
                "not found within the first 1 MiB; not a MetaImage header",
            ));
        }
    }
    if text.trim().is_empty() {
        return Err(Error::format(
            path,
            "header",
            "the file is empty; expected a MetaImage header",
        ));
    }
    let h = parse_header(path, &text)?;
    let mut notes = Vec::new();
    let spacing = match &h.spacing {
        Some(s) => [0, 1, 2].map(|a| s.get(a).copied().unwrap_or(1.0) as f32),
        None => {
            notes.push("no ElementSpacing: 1.0 assumed".into());
            [1.0; 3]
        }
    };
    let affine = h.affine(spacing);
    let had_geometry = h.transform.is_some() || h.offset.is_some();
    let (file, offset) = match &h.data_file {
        Some(name) => (sibling(path, name), 0),
        None => (path.to_path_buf(), offset),
    };
    let start = if h.header_size == -1 {
        Start::FromEnd
    } else {
        Start::Skip {
            lines: 0,
            bytes: h.header_size as u64,
        }
    };
    let desc = DataDesc {
        file,
        offset,
        start,
        compression: if h.compressed {
            Compression::Zlib
        } else {
            Compression::None
        },
        ty: h.ty,
        endian: h.endian,
        sizes: h.sizes,
        spacing,
        sizes_field: "DimSize",
        channels: if h.channels > 1 {
            ChannelAxis::First(h.channels)
        } else {
            ChannelAxis::None
        },
    };
    let (mut vol, mut notes) = load_described(path, &desc, notes)?;
    // MetaImage is ITK's format and ITK's world is LPS+; a valid AnatomicalOrientation
    // (which describes the index axes, e.g. `RAI`) marks the file as anatomical.
    if h.anatomical
        .as_deref()
        .is_some_and(crate::core::anatomy::is_orientation_code)
    {
        vol.try_for_each(|v| {
            v.set_anatomical_space(Some(crate::core::anatomy::AnatomicalSpace::LPS));
            Ok(())
        })?;
    }
    if let Some(m) = affine {
        vol.try_for_each(|v| v.set_world_from_voxel(m))
            .map_err(|e| Error::format(path, "TransformMatrix", e.to_string()))?;
    } else if had_geometry {
        notes.push("TransformMatrix/Offset not 3-D: spacing only".into());
    }
    Ok((vol, notes))
}

fn met_type(data: &VoxelData) -> &'static str {
    match data {
        VoxelData::U8(_) => "MET_UCHAR",
        VoxelData::U16(_) => "MET_USHORT",
        VoxelData::F32(_) => "MET_FLOAT",
    }
}

/// Writes `volume` as a MetaImage with attached data (`.mha`, `ElementDataFile =
/// LOCAL`), optionally zlib-compressed (`CompressedData = True`).
pub fn write(path: &Path, volume: &Volume, compress: bool) -> Result<()> {
    let io = |e| Error::io(path, e);
    crate::core::io::refuse_chunk_backed(path, volume)?;
    // Atomic (see `crate::core::output`): a failed write leaves no partial file.
    let mut out = crate::core::output::AtomicFile::create(path)?;
    let w = out.writer();
    write_header(w, volume, compress).map_err(io)?;
    if compress {
        let mut enc = flate2::write::ZlibEncoder::new(w, flate2::Compression::fast());
        super::nrrd::write_samples(&mut enc, volume.data()).map_err(io)?;
        enc.finish().map_err(io)?.flush().map_err(io)?;
    } else {
        super::nrrd::write_samples(w, volume.data()).map_err(io)?;
    }
    out.commit()
}

/// The header [`write`] writes, up to and including `ElementDataFile = LOCAL`.
fn write_header(w: &mut impl Write, volume: &Volume, compress: bool) -> std::io::Result<()> {
    let [x, y, z] = volume.dims();
    // MetaImage is read as ITK's LPS+ world: a volume in another named space is written
    // in LPS coordinates, with the `AnatomicalOrientation` of its index axes.
    let space = volume.anatomical_space();
    let lps = crate::core::anatomy::AnatomicalSpace::LPS;
    let m = match space {
        Some(s) => s.to(&lps) * volume.world_from_voxel(),
        None => volume.world_from_voxel(),
    };
    let orientation = space.map_or(String::new(), |_| {
        let cols = [m.x_axis, m.y_axis, m.z_axis].map(|c| c.truncate());
        format!("AnatomicalOrientation = {}\n", lps.itk_code(cols))
    });
    // Spacing-only volumes keep the wave-1 header; any other affine is written as
    // `TransformMatrix` (unit columns) + `Offset` + `ElementSpacing` (column lengths).
    let geometry = if crate::core::world::is_spacing_diagonal(&m) {
        let [sx, sy, sz] = volume.spacing();
        format!("ElementSpacing = {sx} {sy} {sz}\n")
    } else {
        let cols = [m.x_axis, m.y_axis, m.z_axis].map(|c| c.truncate());
        let l = cols.map(|c| c.length());
        let t = [0, 1, 2].map(|a| {
            let u = cols[a] / l[a];
            format!("{} {} {}", u.x, u.y, u.z)
        });
        let o = m.w_axis;
        format!(
            "TransformMatrix = {} {} {}\nOffset = {} {} {}\nElementSpacing = {} {} {}\n",
            t[0], t[1], t[2], o.x, o.y, o.z, l[0], l[1], l[2]
        )
    };
    let geometry = geometry + &orientation;
    write!(
        w,
        "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n\
         CompressedData = {}\n{geometry}DimSize = {x} {y} {z}\n\
         ElementType = {}\nElementDataFile = LOCAL\n",
        if compress { "True" } else { "False" },
        met_type(volume.data())
    )
}

/// Writes a stack of 2–4 channels as a MetaImage with attached data and
/// `ElementNumberOfChannels` (interleaved, channel fastest); the geometry header as
/// [`write`] writes it. One channel is written by [`write`].
pub fn write_channels(
    path: &Path,
    channels: &crate::core::channels::Channels,
    compress: bool,
) -> Result<()> {
    if channels.len() == 1 {
        return write(path, channels.first(), compress);
    }
    // The single-channel header, with the channel count before ElementType.
    let io = |e| Error::io(path, e);
    let volume = channels.first();
    let mut head = Vec::new();
    write_header(&mut head, volume, compress).map_err(io)?;
    let head = String::from_utf8_lossy(&head).replace(
        "ElementType",
        &format!("ElementNumberOfChannels = {}\nElementType", channels.len()),
    );
    let mut out = crate::core::output::AtomicFile::create(path)?;
    let w = out.writer();
    w.write_all(head.as_bytes()).map_err(io)?;
    let bytes = super::nrrd::interleaved_bytes(channels);
    if compress {
        let mut enc = flate2::write::ZlibEncoder::new(w, flate2::Compression::fast());
        enc.write_all(&bytes).map_err(io)?;
        enc.finish().map_err(io)?.flush().map_err(io)?;
    } else {
        w.write_all(&bytes).map_err(io)?;
    }
    out.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_fields_and_errors() {
        let p = Path::new("t.mhd");
        let h = parse_header(
            p,
            "ObjectType = Image\nNDims = 3\nDimSize = 3 4 5\nElementSpacing = 0.5 1 2\n\
             ElementByteOrderMSB = True\nCompressedData = True\nElementType = MET_SHORT\n\
             ElementDataFile = d.raw\n",
        )
        .unwrap();
        assert_eq!(h.ty, SampleType::I16);
        assert_eq!(h.sizes, vec![3, 4, 5]);
        assert_eq!(h.spacing, Some(vec![0.5, 1.0, 2.0]));
        assert_eq!(h.endian, Endian::Big);
        assert!(h.compressed);
        assert_eq!(h.data_file.as_deref(), Some("d.raw"));
        let cases = [
            (
                "NDims = 3\nDimSize = 3 4\n",
                "DimSize",
                "2 values given; expected 3",
            ),
            (
                "NDims = 3\nDimSize = 3 4 5\nElementType = MET_LONG_LONG\n",
                "ElementType",
                "unsupported `MET_LONG_LONG`",
            ),
            (
                "NDims = 3\nDimSize = 3 4 5\nElementType = MET_UCHAR\n",
                "ElementDataFile",
                "missing",
            ),
            (
                "NDims = 3\nDimSize = 3 4 5\nElementNumberOfChannels = 5\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n",
                "ElementNumberOfChannels",
                "5 channels; at most 4",
            ),
        ];
        for (text, field, msg) in cases {
            let e = parse_header(p, text).unwrap_err().to_string();
            assert!(
                e.contains(&format!("t.mhd: {field}: ")) && e.contains(msg),
                "{e}"
            );
        }
    }
}
