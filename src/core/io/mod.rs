//! Reading and writing volumes and colormaps.
//!
//! [`read_volume`] picks the reader by magic bytes, else by extension: NRRD (`.nrrd`,
//! `.nhdr`), NIfTI-1/2 (`.nii`, `.nii.gz`), MetaImage (`.mha`, `.mhd`), TIFF stacks
//! (`.tif`, `.tiff`). Raw files (`.raw`, `.raw.gz`) carry no header and go through
//! [`raw::read_raw`] with explicit dims and type. Every reader streams samples into one
//! buffer and checks the size against the available memory before allocating; the file
//! types map to our storage types as described in [`decode`]. Each reader returns notes
//! (conversions, dropped axes, replaced non-finite values) for the caller to show.

pub mod colormap;
pub mod decode;
pub mod metaimage;
pub mod nifti;
pub mod nrrd;
pub mod raw;
pub mod tiff;
pub mod zarr;

use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use crate::core::channels::Channels;
use crate::core::error::{Error, Result};
use crate::core::volume::{Volume, validate_spacing};
use decode::{Endian, SampleType};

/// A loaded volume with the notes its reader produced (type conversions, dropped
/// axes, replaced non-finite values). Notes are information, not errors.
pub type Loaded = (Volume, Vec<String>);

/// A loaded stack of 1–4 channels ([`read_channels`]) with its reader's notes.
pub type LoadedChannels = (Channels, Vec<String>);

/// Which channels a reader returns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Want {
    /// Channel 0 only (with a note when the file has more): [`read_volume`].
    First,
    /// Every channel, at most [`crate::core::channels::MAX_CHANNELS`]: [`read_channels`].
    All,
}

/// Where a file's channel axis lies relative to the three spatial axes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ChannelAxis {
    /// One channel.
    None,
    /// `n` channels, the fastest axis (interleaved: MetaImage, NRRD `vector` first).
    First(usize),
    /// `n` channels right after the three spatial axes (planar).
    Last(usize),
}

impl ChannelAxis {
    fn count(self) -> usize {
        match self {
            ChannelAxis::None => 1,
            ChannelAxis::First(n) | ChannelAxis::Last(n) => n,
        }
    }
}

/// Channel 0 of a stack, with a note naming the channels left out.
pub(crate) fn first_channel((channels, mut notes): LoadedChannels) -> Loaded {
    let n = channels.len();
    if n > 1 {
        notes.push(format!(
            "{n} channels: loaded channel 0 (all channels: raycast or render)"
        ));
    }
    let v = channels.into_volumes().swap_remove(0);
    (v, notes)
}

/// The file formats [`read_volume`] knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Nrrd,
    Nifti,
    MetaImage,
    Tiff,
    Raw,
}

/// Opens a volume or data file for reading. Only regular files: a directory is
/// refused by name, and a FIFO, pipe (`<(cmd)`), socket or device is refused with
/// "not seekable" *before* opening it (opening a FIFO blocks until a writer comes;
/// the readers seek and reopen). `--raw` streams instead (see [`raw`]).
pub fn open_file(path: &Path) -> Result<File> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    check_regular(path, &meta)?;
    File::open(path).map_err(|e| Error::io(path, e))
}

/// The refusal of [`open_file`] for `meta`.
pub(crate) fn check_regular(path: &Path, meta: &std::fs::Metadata) -> Result<()> {
    if meta.is_dir() {
        return Err(Error::format(
            path,
            "file",
            "is a directory; expected a volume file",
        ));
    }
    if !meta.is_file() {
        return Err(Error::format(
            path,
            "file",
            "is not a regular file (a pipe, FIFO, socket or device) and volume files are \
             read with seeks: save it to a file first (headerless data can be streamed \
             with --raw)",
        ));
    }
    Ok(())
}

/// Decides the format of `path` from its first bytes, else its extension.
pub fn detect_format(path: &Path) -> Result<Format> {
    let mut head = [0u8; 352];
    let n = {
        let mut f = open_file(path)?;
        let mut n = 0;
        while n < head.len() {
            match f.read(&mut head[n..]) {
                Ok(0) => break,
                Ok(k) => n += k,
                Err(e) => return Err(Error::io(path, e)),
            }
        }
        n
    };
    if n == 0 {
        return Err(Error::format(
            path,
            "file",
            "the file is empty; expected a volume (NRRD, NIfTI, MetaImage, TIFF)",
        ));
    }
    let head = &head[..n];
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    if head.starts_with(b"NRRD") {
        return Ok(Format::Nrrd);
    }
    if head.starts_with(b"II*\0") || head.starts_with(b"MM\0*") || head.starts_with(b"II+\0") {
        return Ok(Format::Tiff);
    }
    if nifti::looks_like_nifti(head) {
        return Ok(Format::Nifti);
    }
    let by_ext = [
        (".nrrd", Format::Nrrd),
        (".nhdr", Format::Nrrd),
        (".nii", Format::Nifti),
        (".nii.gz", Format::Nifti),
        (".mha", Format::MetaImage),
        (".mhd", Format::MetaImage),
        (".tif", Format::Tiff),
        (".tiff", Format::Tiff),
        (".raw", Format::Raw),
        (".raw.gz", Format::Raw),
    ];
    if let Some((_, f)) = by_ext.iter().find(|(ext, _)| name.ends_with(ext)) {
        return Ok(*f);
    }
    if metaimage::looks_like_metaimage(head) {
        return Ok(Format::MetaImage);
    }
    Err(Error::format(
        path,
        "format",
        "unknown file format: expected NRRD (.nrrd/.nhdr), NIfTI (.nii/.nii.gz), MetaImage \
         (.mha/.mhd) or TIFF (.tif); for headerless data use --raw with --dims and --type",
    ))
}

/// Reads a volume with a header, choosing the reader by magic bytes or extension.
/// A multi-channel file gives its channel 0, with a note ([`read_channels`] gives all).
pub fn read_volume(path: &Path) -> Result<Loaded> {
    match detect_format(path)? {
        Format::Nrrd => nrrd::read(path),
        Format::Nifti => nifti::read(path),
        Format::MetaImage => metaimage::read(path),
        Format::Tiff => tiff::read(path),
        Format::Raw => Err(Error::format(
            path,
            "format",
            "a raw file has no header: give --raw FILE --dims X,Y,Z --type u8|u16|f32",
        )),
    }
}

/// Reads every channel of a file (1 to 4): TIFF (ImageJ `channels=`), NRRD (a `list`
/// or `vector` axis first or right after the spatial axes), MetaImage
/// (`ElementNumberOfChannels`); NIfTI gives one channel. More than four channels is
/// an error naming the field.
pub fn read_channels(path: &Path) -> Result<LoadedChannels> {
    match detect_format(path)? {
        Format::Nrrd => nrrd::read_as(path, Want::All),
        Format::Nifti => {
            let (v, notes) = nifti::read(path)?;
            Ok((Channels::new(vec![v])?, notes))
        }
        Format::MetaImage => metaimage::read_as(path, Want::All),
        Format::Tiff => tiff::read_as(path, Want::All),
        Format::Raw => Err(Error::format(
            path,
            "format",
            "a raw file has no header: give --raw FILE --dims X,Y,Z --type u8|u16|f32",
        )),
    }
}

/// How the samples are compressed in the data file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Compression {
    /// Uncompressed.
    None,
    /// A gzip stream (NRRD `encoding: gzip`, `.raw.gz`).
    Gzip,
    /// A zlib stream (MetaImage `CompressedData = True`).
    Zlib,
}

/// Where the samples start in the data file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Start {
    /// After skipping this many lines, then this many bytes (after decompression for
    /// compressed data).
    Skip { lines: u64, bytes: u64 },
    /// The samples are the last bytes of the (uncompressed) file.
    FromEnd,
}

/// What a text header says about its samples; shared by NRRD and MetaImage.
#[derive(Clone, Debug)]
pub(crate) struct DataDesc {
    /// The file holding the samples (the header file itself when attached).
    pub file: PathBuf,
    /// Byte offset of the data in `file` before `start` applies (header length when
    /// attached).
    pub offset: u64,
    pub start: Start,
    pub compression: Compression,
    pub ty: SampleType,
    pub endian: Endian,
    /// Axes of the file, x fastest (any number).
    pub sizes: Vec<usize>,
    /// Spacing of the first three axes.
    pub spacing: [f32; 3],
    /// The header field that holds the sizes (for errors).
    pub sizes_field: &'static str,
    /// The channel axis, which `sizes` does not list.
    pub channels: ChannelAxis,
}

/// The three spatial axes of `sizes`: exactly 3 axes, or more with the extra axes
/// (slowest) reduced to their first index with a note. Returns (dims, total samples).
pub(crate) fn volume_axes(
    path: &Path,
    field: &str,
    sizes: &[usize],
    notes: &mut Vec<String>,
) -> Result<([usize; 3], u64)> {
    if sizes.len() < 3 {
        return Err(Error::format(
            path,
            field,
            format!(
                "{}-D image (sizes {:?}); expected a 3-D volume with at least 2 samples per axis",
                sizes.len(),
                sizes
            ),
        ));
    }
    if sizes.contains(&0) {
        return Err(Error::format(
            path,
            field,
            format!("sizes {sizes:?} contain 0; every axis needs at least 2 samples"),
        ));
    }
    let total = sizes
        .iter()
        .try_fold(1u64, |a, &n| a.checked_mul(n as u64))
        .ok_or_else(|| Error::format(path, field, format!("sizes {sizes:?} overflow")))?;
    let extra: Vec<usize> = sizes[3..].to_vec();
    if extra.iter().any(|&n| n > 1) {
        notes.push(format!(
            "{}-D data (sizes {:?}): loaded the first 3-D volume of {}",
            sizes.len(),
            sizes,
            extra.iter().product::<usize>()
        ));
    }
    Ok(([sizes[0], sizes[1], sizes[2]], total))
}

/// Loads the samples a text header describes: every channel of its channel axis.
pub(crate) fn load_described(
    header: &Path,
    d: &DataDesc,
    mut notes: Vec<String>,
) -> Result<LoadedChannels> {
    let (dims, total) = volume_axes(header, d.sizes_field, &d.sizes, &mut notes)?;
    validate_spacing(d.spacing).map_err(|e| Error::format(header, "spacing", e.to_string()))?;
    let channels = d.channels.count();
    let total = total.saturating_mul(channels as u64);
    // The memory gate sees the channels as a taller volume (same bytes).
    let count = decode::check_size(header, [dims[0], dims[1], dims[2] * channels], d.ty)?;
    let path = &d.file;
    let file = open_file(path).map_err(|e| {
        if path == header {
            e
        } else {
            Error::format(header, "data file", format!("the header's data file {e}"))
        }
    })?;
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let size = d.ty.size() as u64;
    let mut r = BufReader::with_capacity(1 << 16, file);
    let all_bytes = total.saturating_mul(size);
    let seek_to = |pos: u64, r: &mut BufReader<File>| -> Result<()> {
        r.seek(SeekFrom::Start(pos))
            .map_err(|e| Error::io(path, e))?;
        Ok(())
    };
    let data_pos = match d.start {
        Start::FromEnd => {
            if d.compression != Compression::None {
                return Err(Error::format(
                    header,
                    "byte skip",
                    "-1 (data at the end of the file) is only allowed for uncompressed data",
                ));
            }
            if file_len < d.offset + all_bytes {
                return Err(Error::format(
                    path,
                    "data",
                    format!(
                        "file is {file_len} bytes, too short for the {all_bytes} bytes of data the \
                         header's sizes and type need (file truncated)"
                    ),
                ));
            }
            file_len - all_bytes
        }
        Start::Skip { lines, bytes } => {
            let mut pos = d.offset;
            seek_to(pos, &mut r)?;
            for done in 0..lines {
                // Capped like header lines: binary data has no newlines.
                let (n, line) = header_line(&mut r, path)?;
                if n == 0 {
                    return Err(Error::format(
                        path,
                        "line skip",
                        format!("the file ends before the {lines} lines to skip"),
                    ));
                }
                if n > MAX_HEADER && !line.ends_with('\n') {
                    return Err(Error::format(
                        path,
                        "line skip",
                        format!(
                            "line {} of the {lines} to skip is longer than {MAX_HEADER} bytes \
                             (binary data, not text lines)",
                            done + 1
                        ),
                    ));
                }
                pos += n as u64;
            }
            if d.compression == Compression::None {
                pos += bytes;
                decode::check_file_len(path, file_len, pos, all_bytes)?;
            }
            pos
        }
    };
    drop(r);
    let what = match d.compression {
        Compression::None => "the data",
        Compression::Gzip => "the gzip stream",
        Compression::Zlib => "the zlib stream",
    };
    let (compression, start) = (d.compression, d.start);
    let mut open = || -> Result<Box<dyn Read>> {
        let mut f = open_file(path)?;
        f.seek(SeekFrom::Start(data_pos))
            .map_err(|e| Error::io(path, e))?;
        let r = BufReader::with_capacity(1 << 16, f);
        let mut source: Box<dyn Read> = match compression {
            Compression::None => Box::new(r),
            Compression::Gzip => Box::new(flate2::bufread::MultiGzDecoder::new(r)),
            Compression::Zlib => Box::new(flate2::bufread::ZlibDecoder::new(r)),
        };
        if let (Compression::Gzip | Compression::Zlib, Start::Skip { bytes, .. }) =
            (compression, start)
        {
            let skipped = std::io::copy(&mut (&mut source).take(bytes), &mut std::io::sink())
                .map_err(|e| Error::format(path, "data", format!("reading {what} failed: {e}")))?;
            if skipped < bytes {
                return Err(Error::format(
                    path,
                    "byte skip",
                    format!("{what} ends within the {bytes} bytes to skip"),
                ));
            }
        }
        Ok(source)
    };
    let check_end = d.compression != Compression::None && total == count as u64;
    let data = decode::read_stored(
        &mut open,
        decode::Layout {
            ty: d.ty,
            count,
            endian: d.endian,
        },
        path,
        what,
        check_end,
        &mut notes,
    )?;
    let block = match d.channels {
        ChannelAxis::First(_) => 1,
        ChannelAxis::None | ChannelAxis::Last(_) => count / channels,
    };
    let ch = Channels::from_blocks(dims, d.spacing, data, channels, block)
        .map_err(|e| Error::format(header, "data", e.to_string()))?;
    Ok((ch, notes))
}

/// Splits `s` into whitespace-separated numbers of type `T`.
pub(crate) fn parse_list<T: std::str::FromStr>(
    path: &Path,
    field: &str,
    s: &str,
    expected: Option<usize>,
) -> Result<Vec<T>> {
    let mut out = Vec::new();
    for tok in s.split_whitespace() {
        out.push(
            tok.parse::<T>().map_err(|_| {
                Error::format(path, field, format!("`{tok}` is not a valid number"))
            })?,
        );
    }
    if let Some(n) = expected
        && out.len() != n
    {
        return Err(Error::format(
            path,
            field,
            format!("{} values given; expected {n} (one per axis)", out.len()),
        ));
    }
    Ok(out)
}

/// The directory that relative data-file names are resolved against.
pub(crate) fn sibling(header: &Path, name: &str) -> PathBuf {
    let p = Path::new(name);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        header.parent().unwrap_or(Path::new(".")).join(p)
    }
}

/// Longest text header we read before deciding a file is not what it claims.
pub(crate) const MAX_HEADER: usize = 1 << 20;

/// The next line of a text header, at most [`MAX_HEADER`] bytes (a binary file has no
/// newlines), decoded lossily; `(0, "")` at the end of the file.
pub(crate) fn header_line(
    r: &mut impl std::io::BufRead,
    path: &std::path::Path,
) -> crate::core::error::Result<(usize, String)> {
    use std::io::Read;
    let mut line = Vec::new();
    let n = r
        .take(MAX_HEADER as u64 + 1)
        .read_until(b'\n', &mut line)
        .map_err(|e| crate::core::error::Error::io(path, e))?;
    Ok((n, String::from_utf8_lossy(&line).into_owned()))
}

/// Refuses to write a chunk-backed volume ([`Volume::resident`]) with a writer that
/// needs the whole sample array (it holds only the chunks a colormap needed).
pub(crate) fn refuse_chunk_backed(path: &Path, volume: &Volume) -> Result<()> {
    if volume.resident().is_some() {
        return Err(crate::core::Error::invalid(
            "volume",
            format!(
                "{}: the volume is chunk-backed (only some chunks in memory); write it from \
                 its chunk source instead",
                path.display()
            ),
        ));
    }
    Ok(())
}
