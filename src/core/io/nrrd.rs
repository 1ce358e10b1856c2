//! NRRD (teem's "nearly raw raster data"): `.nrrd` with the data attached after a
//! blank line, `.nhdr` with a detached `data file:`. Encodings `raw` and `gzip`;
//! `endian`; `sizes`; spacing from `spacings` or the lengths of `space directions`;
//! `byte skip` (including −1 for raw) and `line skip`. Also the writer used by
//! `sparsevol convert`.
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
use crate::core::channels::Channels;
use crate::core::error::{Error, Result};
use crate::core::volume::{Volume, VoxelData};

/// What an NRRD header says (the fields we use).
#[derive(Clone, Debug, PartialEq)]
pub struct NrrdHeader {
    pub ty: SampleType,
    pub sizes: Vec<usize>,
    pub encoding: Compression,
    pub endian: Option<Endian>,
    /// Per-axis spacing from `spacings` or `space directions` (None where absent).
    pub spacing: Vec<Option<f64>>,
    /// `data file:` when detached.
    pub data_file: Option<String>,
    pub line_skip: u64,
    /// −1 means "the data are the last bytes of the file".
    pub byte_skip: i64,
    /// `kinds:` per axis, lower case (None when absent).
    pub kinds: Option<Vec<String>>,
    /// `space directions:` per axis (None for `none`), when present.
    pub directions: Option<Vec<Option<Vec<f64>>>>,
    /// `space origin:`, when present.
    pub origin: Option<Vec<f64>>,
    /// `space:` (e.g. `left-posterior-superior`), lower case, when present.
    pub space: Option<String>,
}

impl NrrdHeader {
    /// The world affine from `space directions` and `space origin` (SPEC §13), when
    /// the first three axes have 3-vectors; None otherwise (spacing diagonal then).
    pub fn affine(&self) -> Option<glam::DMat4> {
        self.affine_of(0)
    }

    /// True when axis 0 is a channel axis (`list`, `vector`, `N-vector` kind) in front
    /// of three spatial axes: interleaved channels.
    pub fn channels_first(&self) -> bool {
        self.sizes.len() >= 4
            && self
                .kinds
                .as_ref()
                .is_some_and(|k| CHANNEL_KINDS.contains(&k[0].as_str()))
    }

    /// The number of channels on axis 3 when it is a channel axis (planar channels).
    pub fn channels_last(&self) -> Option<usize> {
        let k = self.kinds.as_ref()?;
        (!self.channels_first() && self.sizes.len() >= 4 && CHANNEL_KINDS.contains(&k[3].as_str()))
            .then(|| self.sizes[3])
    }

    /// [`NrrdHeader::affine`] over the three spatial axes starting at `first`.
    fn affine_of(&self, first: usize) -> Option<glam::DMat4> {
        let d = self.directions.as_ref()?;
        let mut cols = [[0.0; 3]; 3];
        for (a, col) in cols.iter_mut().enumerate() {
            let v = d.get(first + a)?.as_ref()?;
            *col = <[f64; 3]>::try_from(v.as_slice()).ok()?;
        }
        let origin = match &self.origin {
            Some(o) => <[f64; 3]>::try_from(o.as_slice()).ok()?,
            None => [0.0; 3],
        };
        Some(crate::core::world::from_columns(cols, origin))
    }
}

/// NRRD kinds of axes that hold positions (or nothing): the only kinds our three
/// spatial axes may have. `???` and `none` are "unknown", taken as spatial.
const SPATIAL_KINDS: [&str; 5] = ["domain", "space", "time", "???", "none"];

/// NRRD kinds of an axis read as channels (first, or right after the spatial axes).
const CHANNEL_KINDS: [&str; 5] = ["list", "vector", "2-vector", "3-vector", "4-vector"];

fn parse_type(path: &Path, s: &str) -> Result<SampleType> {
    let t = s.trim().to_ascii_lowercase();
    Ok(match t.as_str() {
        "signed char" | "int8" | "int8_t" => SampleType::I8,
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => SampleType::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
            SampleType::I16
        }
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => {
            SampleType::U16
        }
        "int" | "signed int" | "int32" | "int32_t" => SampleType::I32,
        "uint" | "unsigned int" | "uint32" | "uint32_t" => SampleType::U32,
        "float" => SampleType::F32,
        "double" => SampleType::F64,
        _ => {
            return Err(Error::format(
                path,
                "type",
                format!(
                    "unsupported type `{}`; expected one of int8, uint8, int16, uint16, int32, \
                     uint32, float, double",
                    s.trim()
                ),
            ));
        }
    })
}

fn parse_vector(path: &Path, field: &str, tok: &str) -> Result<Option<Vec<f64>>> {
    let t = tok.trim();
    if t == "none" {
        return Ok(None);
    }
    let inner = t
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| {
            Error::format(
                path,
                field,
                format!("`{t}` is not a vector like (1,0,0) or none"),
            )
        })?;
    let mut v = Vec::new();
    for c in inner.split(',') {
        let x: f64 = c.trim().parse().map_err(|_| {
            Error::format(
                path,
                field,
                format!("`{}` in `{t}` is not a number", c.trim()),
            )
        })?;
        v.push(x);
    }
    Ok(Some(v))
}

/// Parses an NRRD header (magic line included, up to but not including the blank line
/// before attached data). `path` names the file in errors.
pub fn parse_header(path: &Path, text: &str) -> Result<NrrdHeader> {
    let mut lines = text.lines();
    let magic = lines.next().unwrap_or("").trim_end();
    if !(magic.starts_with("NRRD000") && magic.len() == 8) {
        return Err(Error::format(
            path,
            "magic",
            format!(
                "first line is `{}`; expected NRRD0001..NRRD0005",
                truncate(magic)
            ),
        ));
    }
    let mut ty = None;
    let mut dimension: Option<usize> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut encoding = None;
    let mut endian = None;
    let mut spacings: Option<Vec<Option<f64>>> = None;
    let mut directions: Option<Vec<Option<Vec<f64>>>> = None;
    let mut origin: Option<Vec<f64>> = None;
    let mut space: Option<String> = None;
    let mut data_file = None;
    let mut line_skip = 0u64;
    let mut byte_skip = 0i64;
    let mut kinds: Option<Vec<String>> = None;
    for line in lines {
        let line = line.trim_end_matches('\r');
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        if line.contains(":=") && !line.contains(": ") {
            continue; // key/value pair
        }
        let Some((field, value)) = line.split_once(": ") else {
            if line.contains(":=") {
                continue;
            }
            return Err(Error::format(
                path,
                "header",
                format!("line `{}` is not `field: value`", truncate(line)),
            ));
        };
        let value = value.trim();
        match field.trim().to_ascii_lowercase().as_str() {
            "type" => ty = Some(parse_type(path, value)?),
            "dimension" => {
                let d: usize = value.parse().map_err(|_| {
                    Error::format(path, "dimension", format!("`{value}` is not a number"))
                })?;
                if !(1..=16).contains(&d) {
                    return Err(Error::format(
                        path,
                        "dimension",
                        format!("{d}; expected 1..=16"),
                    ));
                }
                dimension = Some(d);
            }
            "sizes" => sizes = Some(parse_list(path, "sizes", value, None)?),
            "encoding" => {
                encoding = Some(match value.to_ascii_lowercase().as_str() {
                    "raw" => Compression::None,
                    "gzip" | "gz" => Compression::Gzip,
                    other => {
                        return Err(Error::format(
                            path,
                            "encoding",
                            format!("unsupported encoding `{other}`; expected raw or gzip"),
                        ));
                    }
                })
            }
            "endian" => {
                endian = Some(match value.to_ascii_lowercase().as_str() {
                    "little" => Endian::Little,
                    "big" => Endian::Big,
                    other => {
                        return Err(Error::format(
                            path,
                            "endian",
                            format!("`{other}`; expected little or big"),
                        ));
                    }
                })
            }
            "spacings" => {
                let mut v = Vec::new();
                for tok in value.split_whitespace() {
                    v.push(if tok.eq_ignore_ascii_case("nan") {
                        None
                    } else {
                        Some(tok.parse::<f64>().map_err(|_| {
                            Error::format(path, "spacings", format!("`{tok}` is not a number"))
                        })?)
                    });
                }
                spacings = Some(v);
            }
            "space directions" => {
                let mut v = Vec::new();
                for tok in value.split_whitespace() {
                    v.push(parse_vector(path, "space directions", tok)?);
                }
                directions = Some(v);
            }
            "space origin" => {
                origin = Some(parse_vector(path, "space origin", value)?.ok_or_else(|| {
                    Error::format(
                        path,
                        "space origin",
                        "`none`; expected a vector like (0,0,0)",
                    )
                })?)
            }
            "space" => space = Some(value.to_ascii_lowercase()),
            "data file" | "datafile" => {
                if value.starts_with("LIST") || value.split_whitespace().count() > 1 {
                    return Err(Error::format(
                        path,
                        "data file",
                        format!(
                            "`{}`: multi-file data (LIST or a name pattern) is not supported; \
                             expected one file name",
                            truncate(value)
                        ),
                    ));
                }
                data_file = Some(value.to_string());
            }
            "line skip" | "lineskip" => {
                line_skip = value.parse().map_err(|_| {
                    Error::format(
                        path,
                        "line skip",
                        format!("`{value}`; expected a count >= 0"),
                    )
                })?
            }
            "byte skip" | "byteskip" => {
                byte_skip = value
                    .parse()
                    .ok()
                    .filter(|&b: &i64| b >= -1)
                    .ok_or_else(|| {
                        Error::format(path, "byte skip", format!("`{value}`; expected -1 or >= 0"))
                    })?
            }
            "kinds" => {
                kinds = Some(
                    value
                        .split_whitespace()
                        .map(|k| k.to_ascii_lowercase())
                        .collect(),
                )
            }
            _ => {} // content, units, ...: not needed
        }
    }
    let ty =
        ty.ok_or_else(|| Error::format(path, "type", "missing; expected e.g. `type: uint8`"))?;
    let dimension = dimension
        .ok_or_else(|| Error::format(path, "dimension", "missing; expected `dimension: 3`"))?;
    let sizes =
        sizes.ok_or_else(|| Error::format(path, "sizes", "missing; expected `sizes: X Y Z`"))?;
    if sizes.len() != dimension {
        return Err(Error::format(
            path,
            "sizes",
            format!("{} sizes for dimension {dimension}", sizes.len()),
        ));
    }
    let encoding =
        encoding.ok_or_else(|| Error::format(path, "encoding", "missing; expected raw or gzip"))?;
    let per_axis = |v: Option<Vec<Option<f64>>>, field: &str| -> Result<Option<Vec<Option<f64>>>> {
        match v {
            Some(v) if v.len() != dimension => Err(Error::format(
                path,
                field,
                format!("{} values for dimension {dimension}", v.len()),
            )),
            other => Ok(other),
        }
    };
    let spacings = per_axis(spacings, "spacings")?;
    if let Some(k) = &kinds {
        if k.len() != dimension {
            return Err(Error::format(
                path,
                "kinds",
                format!("{} kinds for dimension {dimension}", k.len()),
            ));
        }
        // Our x, y, z are the file's first three axes, or the three after a channel
        // axis (`kinds: vector domain domain domain`); any other vector or colour axis
        // there would load the wrong axes.
        let first = usize::from(dimension >= 4 && CHANNEL_KINDS.contains(&k[0].as_str()));
        if first == 1 && !(1..=crate::core::channels::MAX_CHANNELS).contains(&sizes[0]) {
            return Err(Error::format(
                path,
                "sizes",
                format!(
                    "axis 0 (`{}`) has {} channels; at most {} are supported",
                    truncate(&k[0]),
                    sizes[0],
                    crate::core::channels::MAX_CHANNELS
                ),
            ));
        }
        if let Some(a) = (first..(first + 3).min(dimension))
            .find(|&a| sizes[a] > 1 && !SPATIAL_KINDS.contains(&k[a].as_str()))
        {
            return Err(Error::format(
                path,
                "kinds",
                format!(
                    "axis {a} is `{}` (size {}), not a spatial axis; only files whose first \
                     three axes are spatial (domain, space) are supported: reorder the axes \
                     (e.g. unu permute) so that the {} axis comes last",
                    truncate(&k[a]),
                    sizes[a],
                    truncate(&k[a])
                ),
            ));
        }
    }
    let directions = match directions {
        Some(d) if d.len() != dimension => {
            return Err(Error::format(
                path,
                "space directions",
                format!("{} values for dimension {dimension}", d.len()),
            ));
        }
        d => d,
    };
    let lengths = directions.as_ref().map(|d| {
        d.iter()
            .map(|v| {
                v.as_ref()
                    .map(|v| v.iter().map(|x| x * x).sum::<f64>().sqrt())
            })
            .collect()
    });
    let spacing = lengths
        .or(spacings)
        .unwrap_or_else(|| vec![None; dimension]);
    Ok(NrrdHeader {
        ty,
        sizes,
        encoding,
        endian,
        spacing,
        data_file,
        line_skip,
        byte_skip,
        kinds,
        directions,
        origin,
        space,
    })
}

fn truncate(s: &str) -> String {
    s.chars().take(80).collect()
}

/// Reads an NRRD file (`.nrrd` attached or `.nhdr` detached); channel 0 of a
/// multi-channel file, with a note.
pub fn read(path: &Path) -> Result<Loaded> {
    read_as(path, Want::First).map(super::first_channel)
}

/// Reads an NRRD file with the channels `want` asks for: a channel axis (kind `list`,
/// `vector` or `N-vector`) first (interleaved) or right after the three spatial axes
/// (planar) gives its 1–4 channels.
pub(crate) fn read_as(path: &Path, want: Want) -> Result<LoadedChannels> {
    let file = super::open_file(path)?;
    let mut r = BufReader::new(file);
    let mut text = String::new();
    let mut offset = 0u64;
    loop {
        let (n, s) = header_line(&mut r, path)?;
        offset += n as u64;
        if n == 0 {
            break;
        }
        if s.trim_end_matches(['\r', '\n']).is_empty() {
            break;
        }
        if offset == n as u64 && !s.starts_with("NRRD") {
            return Err(Error::format(
                path,
                "magic",
                "file does not start with NRRD000x; not an NRRD file",
            ));
        }
        text.push_str(&s);
        if text.len() > MAX_HEADER {
            return Err(Error::format(
                path,
                "header",
                "no blank line ending the header within 1 MiB",
            ));
        }
    }
    if text.is_empty() {
        return Err(Error::format(
            path,
            "magic",
            "the file is empty; expected an NRRD header",
        ));
    }
    let h = parse_header(path, &text)?;
    let mut notes = Vec::new();
    let endian = match h.endian {
        Some(e) => e,
        None => {
            if h.ty.size() > 1 {
                notes.push("no `endian:` field: assumed little endian".into());
            }
            Endian::Little
        }
    };
    // The channel axis: first (interleaved), or axis 3 (planar; read only when all
    // channels are wanted, else the first 3-D volume as before).
    let first = usize::from(h.channels_first());
    let mut sizes = h.sizes.clone();
    let channels = if first == 1 {
        ChannelAxis::First(sizes.remove(0))
    } else if let (Some(n), Want::All) = (h.channels_last(), want) {
        if let Some(m) = crate::core::channels::count_problem(n) {
            return Err(Error::format(
                path,
                "sizes",
                format!("axis 3 (channels): {m}"),
            ));
        }
        sizes.remove(3);
        ChannelAxis::Last(n)
    } else {
        ChannelAxis::None
    };
    let spacing = [0, 1, 2].map(|a| {
        h.spacing
            .get(first + a)
            .copied()
            .flatten()
            .map_or(1.0, |s| s as f32)
    });
    if h.spacing.iter().skip(first).take(3).any(|s| s.is_none()) {
        notes.push("an axis has no spacing: 1.0 assumed".into());
    }
    let affine = h.affine_of(first);
    let had_directions = h.directions.is_some();
    let (file, offset) = match &h.data_file {
        Some(name) => (sibling(path, name), 0),
        None => (path.to_path_buf(), offset),
    };
    let start = if h.byte_skip == -1 {
        Start::FromEnd
    } else {
        Start::Skip {
            lines: h.line_skip,
            bytes: h.byte_skip as u64,
        }
    };
    let desc = DataDesc {
        file,
        offset,
        start,
        compression: h.encoding,
        ty: h.ty,
        endian,
        sizes,
        spacing,
        sizes_field: "sizes",
        channels,
    };
    let (mut vol, mut notes) = load_described(path, &desc, notes)?;
    // `space` names the anatomical axes (RAS, LAS, LPS); others (scanner-xyz, …) none.
    let space = h
        .space
        .as_deref()
        .and_then(crate::core::anatomy::AnatomicalSpace::from_nrrd);
    vol.try_for_each(|v| {
        v.set_anatomical_space(space);
        Ok(())
    })?;
    if let Some(m) = affine {
        vol.try_for_each(|v| v.set_world_from_voxel(m))
            .map_err(|e| Error::format(path, "space directions", e.to_string()))?;
    } else if had_directions {
        notes.push("space directions are not 3-vectors: their lengths used as spacing".into());
    }
    Ok((vol, notes))
}

/// NRRD type name and little-endian sample bytes of a volume.
pub(crate) fn type_name(data: &VoxelData) -> &'static str {
    match data {
        VoxelData::U8(_) => "uint8",
        VoxelData::U16(_) => "uint16",
        VoxelData::F32(_) => "float",
    }
}

/// Writes the samples as little-endian bytes, in chunks.
pub(crate) fn write_samples(w: &mut impl Write, data: &VoxelData) -> std::io::Result<()> {
    match data {
        VoxelData::U8(v) => w.write_all(v),
        VoxelData::U16(v) => {
            for c in v.chunks(1 << 16) {
                let b: Vec<u8> = c.iter().flat_map(|x| x.to_le_bytes()).collect();
                w.write_all(&b)?;
            }
            Ok(())
        }
        VoxelData::F32(v) => {
            for c in v.chunks(1 << 16) {
                let b: Vec<u8> = c.iter().flat_map(|x| x.to_le_bytes()).collect();
                w.write_all(&b)?;
            }
            Ok(())
        }
    }
}

/// Writes `volume` as an attached NRRD (`.nrrd`), raw or gzip-compressed. Spacing is
/// written with `spacings` in the shortest form that reads back bit-exact. Written
/// atomically (see [`crate::core::output`]): a failed write leaves no partial file.
pub fn write(path: &Path, volume: &Volume, gzip: bool) -> Result<()> {
    let io = |e| Error::io(path, e);
    crate::core::io::refuse_chunk_backed(path, volume)?;
    let mut out = crate::core::output::AtomicFile::create(path)?;
    let w = out.writer();
    let [x, y, z] = volume.dims();
    let m = volume.world_from_voxel();
    // Spacing-only volumes keep the wave-1 header (`spacings`); any other affine is
    // written as `space directions` + `space origin` (f64 `{}` is the shortest text
    // that reads back bit-exact).
    // A named anatomical space is written as `space:` (which replaces `space dimension`
    // and needs `space directions`).
    let space = volume.anatomical_space();
    let geometry = if crate::core::world::is_spacing_diagonal(&m) && space.is_none() {
        let [sx, sy, sz] = volume.spacing();
        format!("spacings: {sx} {sy} {sz}\n")
    } else {
        let v = |c: glam::DVec3| format!("({},{},{})", c.x, c.y, c.z);
        let space = space.map_or("space dimension: 3".to_string(), |s| {
            format!("space: {}", s.nrrd_name())
        });
        format!(
            "{space}\nspace directions: {} {} {}\nspace origin: {}\n",
            v(m.x_axis.truncate()),
            v(m.y_axis.truncate()),
            v(m.z_axis.truncate()),
            v(m.w_axis.truncate())
        )
    };
    write!(
        w,
        "NRRD0004\n# written by sparsevol\ntype: {}\ndimension: 3\nsizes: {x} {y} {z}\n\
         {geometry}kinds: domain domain domain\nendian: little\nencoding: {}\n\n",
        type_name(volume.data()),
        if gzip { "gzip" } else { "raw" }
    )
    .map_err(io)?;
    if gzip {
        let mut enc = flate2::write::GzEncoder::new(w, flate2::Compression::fast());
        write_samples(&mut enc, volume.data()).map_err(io)?;
        enc.finish().map_err(io)?.flush().map_err(io)?;
    } else {
        write_samples(w, volume.data()).map_err(io)?;
    }
    out.commit()
}

/// Writes a stack of 2–4 channels as an attached NRRD with the channels interleaved
/// on a first `vector` axis (`sizes: C X Y Z`, `kinds: vector domain domain domain`),
/// raw or gzip; the geometry as [`write`] writes it, with `nan` / `none` for the
/// channel axis. One channel is written by [`write`].
pub fn write_channels(path: &Path, channels: &Channels, gzip: bool) -> Result<()> {
    if channels.len() == 1 {
        return write(path, channels.first(), gzip);
    }
    let io = |e| Error::io(path, e);
    let volume = channels.first();
    let mut out = crate::core::output::AtomicFile::create(path)?;
    let w = out.writer();
    let [x, y, z] = volume.dims();
    let m = volume.world_from_voxel();
    let geometry = if crate::core::world::is_spacing_diagonal(&m) {
        let [sx, sy, sz] = volume.spacing();
        format!("spacings: nan {sx} {sy} {sz}\n")
    } else {
        let v = |c: glam::DVec3| format!("({},{},{})", c.x, c.y, c.z);
        format!(
            "space dimension: 3\nspace directions: none {} {} {}\nspace origin: {}\n",
            v(m.x_axis.truncate()),
            v(m.y_axis.truncate()),
            v(m.z_axis.truncate()),
            v(m.w_axis.truncate())
        )
    };
    write!(
        w,
        "NRRD0004\n# written by sparsevol\ntype: {}\ndimension: 4\nsizes: {} {x} {y} {z}\n\
         {geometry}kinds: vector domain domain domain\nendian: little\nencoding: {}\n\n",
        type_name(volume.data()),
        channels.len(),
        if gzip { "gzip" } else { "raw" }
    )
    .map_err(io)?;
    let bytes = interleaved_bytes(channels);
    if gzip {
        let mut enc = flate2::write::GzEncoder::new(w, flate2::Compression::fast());
        enc.write_all(&bytes).map_err(io)?;
        enc.finish().map_err(io)?.flush().map_err(io)?;
    } else {
        w.write_all(&bytes).map_err(io)?;
    }
    out.commit()
}

/// The samples of every channel, channel fastest, little endian.
pub(crate) fn interleaved_bytes(channels: &Channels) -> Vec<u8> {
    let vols = channels.volumes();
    let n = vols[0].data().len();
    let size = vols[0].voxel_type().size();
    let mut out = Vec::with_capacity(n * vols.len() * size);
    for i in 0..n {
        for v in vols {
            match v.data() {
                VoxelData::U8(d) => out.push(d[i]),
                VoxelData::U16(d) => out.extend_from_slice(&d[i].to_le_bytes()),
                VoxelData::F32(d) => out.extend_from_slice(&d[i].to_le_bytes()),
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_fields() {
        let h = parse_header(
            Path::new("t.nhdr"),
            "NRRD0004\n# c\ntype: short\ndimension: 3\nsizes: 4 5 6\n\
             space directions: (2,0,0) (0,3,0) (0,0,4)\nendian: big\nencoding: gz\n\
             data file: x.raw.gz\nbyte skip: 7\nfoo:=bar\n",
        )
        .unwrap();
        assert_eq!(h.ty, SampleType::I16);
        assert_eq!(h.sizes, vec![4, 5, 6]);
        assert_eq!(h.spacing, vec![Some(2.0), Some(3.0), Some(4.0)]);
        assert_eq!(h.endian, Some(Endian::Big));
        assert_eq!(h.encoding, Compression::Gzip);
        assert_eq!(h.data_file.as_deref(), Some("x.raw.gz"));
        assert_eq!(h.byte_skip, 7);
    }

    #[test]
    fn header_errors_name_the_field() {
        let p = Path::new("t.nrrd");
        let cases = [
            ("NRRD0004\ntype: long long\n", "type", "unsupported type"),
            (
                "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2\nencoding: raw\n",
                "sizes",
                "2 sizes for dimension 3",
            ),
            (
                "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: bzip2\n",
                "encoding",
                "unsupported encoding `bzip2`",
            ),
            (
                "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\n",
                "encoding",
                "missing",
            ),
            ("P5\n", "magic", "expected NRRD"),
        ];
        for (text, field, msg) in cases {
            let e = parse_header(p, text).unwrap_err().to_string();
            assert!(
                e.contains(&format!("t.nrrd: {field}: ")) && e.contains(msg),
                "{e}"
            );
        }
    }
}
