//! OME-Zarr: multiscale chunked volumes (Zarr v2 and v3, OME-NGFF 0.4 and 0.5) read
//! with the `zarrs` crate, from a directory or an HTTP URL, and written as OME-NGFF 0.5.
//!
//! - [`open`] opens one resolution level as a [`ZarrSource`], a
//!   [`ChunkSource`](crate::core::chunked::ChunkSource) read chunk by chunk, whose
//!   [`ZarrSource::read_volume`] is the whole-volume read every command gets.
//! - [`write_ome_zarr`] streams any chunk source into an OME-NGFF 0.5 pyramid.
//!
//! Levels come from the multiscale `datasets`; each level's `coordinateTransformations`
//! (scale, then translation, then the multiscale-wide ones) become the volume's
//! `world_from_voxel`. Axes are matched by name: `x`, `y`, `z` wherever they stand;
//! `t`, `c` and other non-spatial axes are read at index 0 with a note. Codecs are
//! those `zarrs` is built with here: blosc, zstd, gzip, sharding (with crc32c).

pub mod http;
pub mod ome;
pub mod source;
pub mod store;
pub mod write;

use std::path::Path;

use glam::DMat4;
use zarrs::array::Array;

pub use source::{LevelInfo, Native, ZarrSource};
pub use store::{Location, is_zarr};
pub use write::{Downsample, WriteOptions, Written, write_ome_zarr};

use crate::core::error::{Error, Result};
use crate::core::io::Loaded;
use store::{NodeKind, NodeMeta, Store, node_meta};

/// Which resolution level to read.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Level {
    /// Level N (0 is the finest).
    Index(usize),
    /// The finest level whose whole-volume read passes the memory gate
    /// ([`crate::core::budget`], including the preparation the caller plans with
    /// [`crate::core::budget::with_plan`]).
    #[default]
    Auto,
}

impl Level {
    /// `N` or `auto`.
    pub fn parse(s: &str) -> Result<Level> {
        let t = s.trim();
        if t.eq_ignore_ascii_case("auto") {
            return Ok(Level::Auto);
        }
        t.parse::<usize>().map(Level::Index).map_err(|_| {
            Error::invalid(
                "--level",
                format!("`{s}`: expected a level number (0 is the finest) or `auto`"),
            )
        })
    }
}

/// The node holding the image: the root, or `0/` under a bioformats2raw layout.
fn find_image(store: &Store, loc: &Location) -> Result<(String, NodeMeta)> {
    let root = node_meta(store, loc, "")?;
    if root.kind == NodeKind::Group
        && ome::find_multiscales(&root.attrs).is_none()
        && root.attrs.get("bioformats2raw.layout").is_some()
    {
        return Ok(("0/".to_string(), node_meta(store, loc, "0/")?));
    }
    Ok((String::new(), root))
}

/// The metadata file that holds a node's attributes (for messages).
fn attrs_file(meta: &NodeMeta, prefix: &str) -> String {
    meta.raw
        .iter()
        .map(|(k, _)| k.clone())
        .find(|k| k.ends_with("zarr.json") || k.ends_with(".zattrs"))
        .unwrap_or_else(|| format!("{prefix}zarr.json"))
}

/// Opens level `level` of the OME-Zarr image (or plain 3-D+ Zarr array) at
/// `path_or_url`: a directory, or an `http://` URL of the hierarchy's root.
/// Reads metadata only (one small document per level).
pub fn open(path_or_url: &str, level: Level) -> Result<ZarrSource> {
    let loc = Location::parse(path_or_url);
    let store = loc.open()?;
    let (prefix, image) = find_image(&store, &loc)?;
    let mut notes = Vec::new();
    let ms = match image.kind {
        NodeKind::Group => {
            let ms = ome::parse(&image.attrs).map_err(|e| {
                Error::format(loc.of_key(&attrs_file(&image, &prefix)), e.field, e.message)
            })?;
            if !matches!(ms.version.as_str(), "0.4" | "0.5") {
                notes.push(format!(
                    "OME-NGFF version {:?}: read as 0.4/0.5",
                    ms.version
                ));
            }
            ms
        }
        NodeKind::Array => {
            notes.push(
                "a plain Zarr array without OME-NGFF metadata: unit spacing, no origin".into(),
            );
            ome::Multiscale {
                version: String::new(),
                name: None,
                axes: image.dimension_names.as_ref().map(|names| {
                    names
                        .iter()
                        .map(|n| ome::Axis {
                            name: n.clone(),
                            kind: None,
                            unit: None,
                        })
                        .collect()
                }),
                datasets: vec![ome::Dataset {
                    path: String::new(),
                    scale: Vec::new(),
                    translation: Vec::new(),
                }],
                notes: Vec::new(),
            }
        }
    };
    notes.extend(ms.notes.iter().cloned());
    // Every level's metadata: the auto choice and `levels()` need their sizes.
    let mut arrays = Vec::with_capacity(ms.datasets.len());
    let mut infos = Vec::with_capacity(ms.datasets.len());
    let mut level_metas = Vec::with_capacity(ms.datasets.len());
    for (i, d) in ms.datasets.iter().enumerate() {
        let key = if d.path.is_empty() {
            prefix.clone()
        } else {
            format!("{prefix}{}/", d.path)
        };
        let meta = if key == prefix {
            None
        } else {
            let m = node_meta(&store, &loc, &key)?;
            if m.kind != NodeKind::Array {
                return Err(Error::format(
                    loc.of_key(&attrs_file(&image, &prefix)),
                    format!("multiscales[0].datasets[{i}].path"),
                    format!("`{}` is a group, not an array", d.path),
                ));
            }
            Some(m)
        };
        let array = Array::open(store.clone(), &format!("/{}", key.trim_end_matches('/')))
            .map_err(|e| {
                Error::format(
                    loc.of_key(if key.is_empty() { "zarr.json" } else { &key }),
                    "array metadata",
                    e.to_string(),
                )
            })?;
        let shape = array.shape().to_vec();
        let axes = ms.axes.as_deref();
        let (map, _) = ome::map_axes(axes, &shape).map_err(|e| {
            Error::format(loc.of_key(&attrs_file(&image, &prefix)), e.field, e.message)
        })?;
        let native = Native::of(&array);
        infos.push(LevelInfo {
            path: d.path.clone(),
            dims: map.array_axis.map(|d| shape[d] as usize),
            sample_bytes: native.map_or(0, Native::size),
        });
        arrays.push((key, array, native));
        level_metas.push(meta);
    }
    let chosen = match level {
        Level::Index(n) => {
            if n >= infos.len() {
                return Err(Error::invalid(
                    "--level",
                    format!(
                        "level {n} of {}: the image has levels 0..={} ({})",
                        loc.describe(),
                        infos.len() - 1,
                        level_list(&infos)
                    ),
                ));
            }
            n
        }
        Level::Auto => choose_auto(&loc, &infos, &arrays, &mut notes)?,
    };
    let (key, array, _) = arrays.swap_remove(chosen);
    let shape = array.shape().to_vec();
    let (map, axis_notes) = ome::map_axes(ms.axes.as_deref(), &shape)
        .map_err(|e| Error::format(loc.of_key(&attrs_file(&image, &prefix)), e.field, e.message))?;
    notes.extend(axis_notes);
    let d = &ms.datasets[chosen];
    let axis_value =
        |v: &[f64], a: usize, default: f64| v.get(map.array_axis[a]).copied().unwrap_or(default);
    let scale: [f64; 3] = std::array::from_fn(|a| axis_value(&d.scale, a, 1.0));
    let origin: [f64; 3] = std::array::from_fn(|a| axis_value(&d.translation, a, 0.0));
    let world: DMat4 = crate::core::world::from_columns(
        [
            [scale[0], 0.0, 0.0],
            [0.0, scale[1], 0.0],
            [0.0, 0.0, scale[2]],
        ],
        origin,
    );
    crate::core::world::validate(&world, "coordinateTransformations").map_err(|e| {
        Error::format(
            loc.of_key(&attrs_file(&image, &prefix)),
            "coordinateTransformations",
            e.to_string(),
        )
    })?;
    let mut metas: Vec<&NodeMeta> = vec![&image];
    if let Some(m) = &level_metas[chosen] {
        metas.push(m);
    }
    let identity = store::identity(&loc, &key, &metas);
    source::build(array, loc, &key, chosen, infos, map, world, identity, notes)
}

fn level_list(infos: &[LevelInfo]) -> String {
    infos
        .iter()
        .enumerate()
        .map(|(i, l)| format!("{i}: {}x{}x{}", l.dims[0], l.dims[1], l.dims[2]))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The finest level whose whole read fits the memory gate.
fn choose_auto(
    loc: &Location,
    infos: &[LevelInfo],
    arrays: &[(String, Array<Store>, Option<Native>)],
    notes: &mut Vec<String>,
) -> Result<usize> {
    let avail = crate::core::budget::available();
    let mut first_refusal = None;
    for (i, info) in infos.iter().enumerate() {
        let Some(native) = arrays[i].2 else {
            return Ok(i); // the open reports the unsupported type
        };
        let e = source::estimate(info.dims, native);
        match e.check_against(&format!("reading level {i}"), avail) {
            Ok(()) => {
                if i > 0 {
                    notes.push(format!(
                        "--level auto: read level {i} ({}x{}x{}); finer levels do not fit the \
                         memory available ({})",
                        info.dims[0],
                        info.dims[1],
                        info.dims[2],
                        first_refusal.unwrap_or_default()
                    ));
                }
                return Ok(i);
            }
            Err(err) => {
                first_refusal.get_or_insert_with(|| err.to_string());
            }
        }
    }
    Err(Error::format(
        loc.path(),
        "level",
        format!(
            "no level fits the memory available ({}); levels: {}",
            first_refusal.unwrap_or_default(),
            level_list(infos)
        ),
    ))
}

/// Reads level `level` of the image at `path` (a directory or URL) as a volume, with
/// `progress` called as chunks decode.
pub fn read(path: &Path, level: Level, progress: &(dyn Fn(u64, u64) + Sync)) -> Result<Loaded> {
    let src = open(&path.to_string_lossy(), level)?;
    src.read_volume(progress)
}
