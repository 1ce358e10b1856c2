//! Multi-page TIFF stacks (`.tif`, `.tiff`), one grey page per z slice, read page by
//! page with the `tiff` crate. ImageJ's `ImageDescription` is honoured: `spacing=`
//! gives z spacing, `slices=`/`images=` the page count, `channels=` 1–4 give the
//! channels of the first frame ([`super::read_channels`]; [`read`] keeps channel 1,
//! with a note, as for `frames=` > 1); x/y spacing come from
//! `XResolution`/`YResolution` (pixels per unit).

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use ::tiff::decoder::{Decoder, DecodingResult, Limits};
use ::tiff::tags::Tag;

use super::decode::{self, SampleType, Samples};
use super::{Loaded, LoadedChannels, Want};
use crate::core::channels::Channels;
use crate::core::error::{Error, Result};

/// What ImageJ writes into `ImageDescription` (the fields we use).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImageJInfo {
    pub images: Option<usize>,
    pub slices: Option<usize>,
    pub channels: Option<usize>,
    pub frames: Option<usize>,
    pub spacing: Option<f64>,
    pub unit: Option<String>,
}

/// Parses ImageJ's `key=value` description; None when it is not ImageJ's.
pub fn parse_imagej(desc: &str) -> Option<ImageJInfo> {
    if !desc.starts_with("ImageJ=") {
        return None;
    }
    let mut info = ImageJInfo::default();
    for line in desc.lines() {
        let Some((k, v)) = line.split_once('=') else {
            continue;
        };
        let v = v.trim();
        match k.trim() {
            "images" => info.images = v.parse().ok(),
            "slices" => info.slices = v.parse().ok(),
            "channels" => info.channels = v.parse().ok(),
            "frames" => info.frames = v.parse().ok(),
            "spacing" => info.spacing = v.parse().ok().filter(|s: &f64| s.is_finite() && *s > 0.0),
            "unit" => info.unit = Some(v.to_string()),
            _ => {}
        }
    }
    Some(info)
}

/// The decoder's limits: pages as large as memory allows (each is checked against
/// [`decode::check_size`] first), but tag values capped at 16 MiB, because the decoder
/// allocates a tag's declared count before reading it (found by fuzzing: a corrupt
/// count asked for 44 GB).
fn limits() -> Limits {
    let mut l = Limits::default();
    l.decoding_buffer_size = usize::try_from(decode::memory_limit()).unwrap_or(usize::MAX);
    l.ifd_value_size = 16 << 20;
    l
}

fn tiff_err(path: &Path, page: usize, e: ::tiff::TiffError) -> Error {
    let msg = match &e {
        ::tiff::TiffError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            "truncated: the file ends inside this page's directory or pixel data".to_string()
        }
        ::tiff::TiffError::IoError(io) => format!("reading failed: {io}"),
        _ => e.to_string(),
    };
    Error::format(path, format!("page {page}"), msg)
}

fn resolution(dec: &mut Decoder<BufReader<File>>, tag: Tag) -> Option<f64> {
    let v = dec.find_tag(tag).ok()??;
    let res = match v {
        ::tiff::decoder::ifd::Value::Rational(n, d) if d != 0 => n as f64 / d as f64,
        other => other.into_f64().ok()?,
    };
    (res.is_finite() && res > 0.0).then(|| 1.0 / res)
}

fn type_of(r: &DecodingResult) -> Option<SampleType> {
    Some(match r {
        DecodingResult::U8(_) => SampleType::U8,
        DecodingResult::I8(_) => SampleType::I8,
        DecodingResult::U16(_) => SampleType::U16,
        DecodingResult::I16(_) => SampleType::I16,
        DecodingResult::U32(_) => SampleType::U32,
        DecodingResult::I32(_) => SampleType::I32,
        DecodingResult::F32(_) => SampleType::F32,
        DecodingResult::F64(_) => SampleType::F64,
        _ => return None,
    })
}

/// Reads a multi-page grey TIFF as a volume (page = z slice); channel 1 of an ImageJ
/// hyperstack, with a note.
pub fn read(path: &Path) -> Result<Loaded> {
    read_as(path, Want::First).map(super::first_channel)
}

/// Reads a TIFF stack with the channels `want` asks for: every channel of frame 1 of
/// an ImageJ hyperstack (`channels=` 1–4, pages in ImageJ's c, z, t order) for
/// [`Want::All`], channel 1 for [`Want::First`].
pub(crate) fn read_as(path: &Path, want: Want) -> Result<LoadedChannels> {
    let f = super::open_file(path)?;
    let mut dec = Decoder::new(BufReader::new(f))
        .map_err(|e| tiff_err(path, 0, e))?
        .with_limits(limits());
    let mut notes = Vec::new();
    let (w, h) = dec.dimensions().map_err(|e| tiff_err(path, 0, e))?;
    let color = dec.colortype().map_err(|e| tiff_err(path, 0, e))?;
    if !matches!(color, ::tiff::ColorType::Gray(_)) {
        return Err(Error::format(
            path,
            "page 0",
            format!("colour type {color:?}; expected single-channel grey pages"),
        ));
    }
    let ij = dec
        .find_tag(Tag::ImageDescription)
        .ok()
        .flatten()
        .and_then(|v| v.into_string().ok())
        .and_then(|d| parse_imagej(&d));
    let sx = resolution(&mut dec, Tag::XResolution);
    let sy = resolution(&mut dec, Tag::YResolution);
    let channels = ij.as_ref().and_then(|i| i.channels).unwrap_or(1).max(1);
    let frames = ij.as_ref().and_then(|i| i.frames).unwrap_or(1).max(1);
    let slices = ij.as_ref().and_then(|i| i.slices.or(i.images));
    let all = want == Want::All;
    if all {
        if let Some(m) = crate::core::channels::count_problem(channels) {
            return Err(Error::format(
                path,
                "ImageDescription",
                format!("ImageJ channels={channels}: {m}"),
            ));
        }
        if frames > 1 {
            notes.push(format!(
                "ImageJ hyperstack with {frames} frames: loaded the {channels} channel(s) of frame 1"
            ));
        }
    } else if channels > 1 || frames > 1 {
        notes.push(format!(
            "ImageJ hyperstack with {channels} channels and {frames} frames: loaded channel 1 of frame 1"
        ));
    }
    // Pages read: every page of the first frame for all channels, else every
    // `channels`-th (channel 1).
    let stride = if all { 1 } else { channels };
    let per_slice = if all { channels } else { 1 };
    let spacing_z = ij.as_ref().and_then(|i| i.spacing);
    let spacing = [sx, sy, spacing_z].map(|s| s.map_or(1.0, |s| s as f32));
    if ij.is_none() {
        notes.push("not an ImageJ TIFF: z spacing 1.0 assumed".into());
    }
    if let Some(u) = ij.as_ref().and_then(|i| i.unit.clone()) {
        notes.push(format!("spacing unit: {u}"));
    }
    let (w, h) = (w as usize, h as usize);
    // Refuse absurd pages before the decoder allocates one.
    let guess = match color {
        ::tiff::ColorType::Gray(b) if b <= 8 => SampleType::U8,
        ::tiff::ColorType::Gray(b) if b <= 16 => SampleType::U16,
        _ => SampleType::F32,
    };
    decode::check_size(path, [w, h, 2], guess)?;
    let page_len = w * h;
    let mut out: Option<Samples> = None;
    let mut page = 0usize;
    let mut z = 0usize;
    // Count the pages (directories only, no pixel data) so that the volume is
    // allocated once at its final size, from what the file holds: ImageJ's
    // `slices=` is a claim (a corrupt one said 5000000) and only caps the count.
    let mut pages = 1usize;
    while dec.more_images() {
        dec.next_image().map_err(|e| tiff_err(path, pages, e))?;
        pages += 1;
    }
    dec.seek_to_image(0).map_err(|e| tiff_err(path, 0, e))?;
    let held = pages.div_ceil(channels);
    let want_z = match slices {
        Some(n) if n < held => n.max(1),
        Some(n) => {
            if n > held {
                notes.push(format!(
                    "ImageJ says {n} slices but the file holds {held}: {held} used"
                ));
            }
            held
        }
        None => held,
    };
    loop {
        let (pw, ph) = dec.dimensions().map_err(|e| tiff_err(path, page, e))?;
        if (pw as usize, ph as usize) != (w, h) {
            return Err(Error::format(
                path,
                format!("page {page}"),
                format!("{pw}x{ph} pixels; page 0 was {w}x{h} (all pages of a stack must match)"),
            ));
        }
        // With channels interleaved (ImageJ order c, z, t), z slice k of channel c is
        // page k·channels + c.
        if page.is_multiple_of(stride) {
            let img = dec.read_image().map_err(|e| tiff_err(path, page, e))?;
            let ty = type_of(&img).ok_or_else(|| {
                Error::format(
                    path,
                    format!("page {page}"),
                    "unsupported sample type (f16 or 64-bit integers)",
                )
            })?;
            if img_len(&img) != page_len {
                return Err(Error::format(
                    path,
                    format!("page {page}"),
                    format!(
                        "{} samples; expected {page_len} ({w}x{h}, one grey channel)",
                        img_len(&img)
                    ),
                ));
            }
            if out.is_none() {
                decode::check_size(path, [w, h, (want_z * per_slice).max(2)], ty)?;
            }
            append(
                &mut out,
                img,
                (want_z * per_slice).saturating_mul(page_len),
                path,
                page,
                ty,
            )?;
            z += 1;
            if z >= want_z * per_slice {
                break;
            }
        }
        if !dec.more_images() {
            break;
        }
        dec.next_image().map_err(|e| tiff_err(path, page + 1, e))?;
        page += 1;
    }
    // Whole slices only (a file ending inside a slice's channels drops that slice).
    let z_pages = z;
    let z = z / per_slice;
    if z < want_z {
        notes.push(format!("{want_z} slices expected but {z} read: {z} used"));
    }
    let mut samples = out.ok_or_else(|| Error::format(path, "pages", "no pages"))?;
    if z_pages != z * per_slice {
        truncate(&mut samples, z * per_slice * page_len);
    }
    let data = decode::to_storage(samples, &mut notes);
    let ch = Channels::from_blocks([w, h, z], spacing, data, per_slice, page_len)
        .map_err(|e| Error::format(path, "data", e.to_string()))?;
    Ok((ch, notes))
}

fn truncate(s: &mut Samples, n: usize) {
    match s {
        Samples::U8(v) => v.truncate(n),
        Samples::I8(v) => v.truncate(n),
        Samples::U16(v) => v.truncate(n),
        Samples::I16(v) => v.truncate(n),
        Samples::U32(v) => v.truncate(n),
        Samples::I32(v) => v.truncate(n),
        Samples::F32(v) => v.truncate(n),
        Samples::F64(v) => v.truncate(n),
    }
}

fn img_len(r: &DecodingResult) -> usize {
    match r {
        DecodingResult::U8(v) => v.len(),
        DecodingResult::I8(v) => v.len(),
        DecodingResult::U16(v) => v.len(),
        DecodingResult::I16(v) => v.len(),
        DecodingResult::U32(v) => v.len(),
        DecodingResult::I32(v) => v.len(),
        DecodingResult::F32(v) => v.len(),
        DecodingResult::F64(v) => v.len(),
        _ => 0,
    }
}

fn append(
    out: &mut Option<Samples>,
    img: DecodingResult,
    capacity: usize,
    path: &Path,
    page: usize,
    ty: SampleType,
) -> Result<()> {
    macro_rules! push {
        ($($v:ident),*) => {
            match (out.as_mut(), img) {
                $(
                    (None, DecodingResult::$v(p)) => {
                        let mut v = crate::core::budget::try_with_capacity(
                            capacity.max(p.len()),
                            "the TIFF stack",
                        )
                        .map_err(|e| Error::format(path, "pages", e.to_string()))?;
                        v.extend_from_slice(&p);
                        *out = Some(Samples::$v(v));
                    }
                    (Some(Samples::$v(v)), DecodingResult::$v(p)) => v.extend_from_slice(&p),
                )*
                _ => {
                    return Err(Error::format(
                        path,
                        format!("page {page}"),
                        format!("sample type {ty} differs from page 0 (all pages of a stack must match)"),
                    ))
                }
            }
        };
    }
    push!(U8, I8, U16, I16, U32, I32, F32, F64);
    Ok(())
}
