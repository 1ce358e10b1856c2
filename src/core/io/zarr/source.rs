//! One resolution level of an OME-Zarr image as a [`ChunkSource`], and the parallel
//! whole-volume read built on it.
//!
//! The source's chunk is the array's read granularity: the chunk, or for a sharded
//! array the inner chunk (one contiguous byte range of a shard). Non-spatial axes
//! (time, channel) are read at index 0. Samples come back x fastest whatever the
//! order of the array's axes.

use std::sync::atomic::{AtomicU64, Ordering};

use glam::DMat4;
use rayon::prelude::*;
use zarrs::array::data_type::{
    Float32DataType, Float64DataType, Int8DataType, Int16DataType, Int32DataType, Int64DataType,
    UInt8DataType, UInt16DataType, UInt32DataType, UInt64DataType,
};
use zarrs::array::{Array, ArrayMetadata, ArrayShardedExt, ArraySubset};

use super::ome::{AxisMap, Role};
use super::store::{Location, Store};
use crate::core::budget;
use crate::core::chunked::ChunkSource;
use crate::core::error::{Error, Result};
use crate::core::io::Loaded;
use crate::core::io::decode::{self, Samples};
use crate::core::volume::{Volume, VoxelData, VoxelType, validate_dims};

/// A Zarr data type we read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Native {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
    F64,
}

impl Native {
    pub(super) fn of(array: &Array<Store>) -> Option<Native> {
        let t = array.data_type();
        Some(if t.is::<UInt8DataType>() {
            Native::U8
        } else if t.is::<Int8DataType>() {
            Native::I8
        } else if t.is::<UInt16DataType>() {
            Native::U16
        } else if t.is::<Int16DataType>() {
            Native::I16
        } else if t.is::<UInt32DataType>() {
            Native::U32
        } else if t.is::<Int32DataType>() {
            Native::I32
        } else if t.is::<UInt64DataType>() {
            Native::U64
        } else if t.is::<Int64DataType>() {
            Native::I64
        } else if t.is::<Float32DataType>() {
            Native::F32
        } else if t.is::<Float64DataType>() {
            Native::F64
        } else {
            return None;
        })
    }

    /// Bytes per sample.
    pub fn size(self) -> usize {
        match self {
            Native::U8 | Native::I8 => 1,
            Native::U16 | Native::I16 => 2,
            Native::U32 | Native::I32 | Native::F32 => 4,
            Native::U64 | Native::I64 | Native::F64 => 8,
        }
    }

    /// What [`ZarrSource::read_chunk`] returns: the type itself for our storage
    /// types, else f32.
    pub fn chunk_type(self) -> VoxelType {
        match self {
            Native::U8 => VoxelType::U8,
            Native::U16 => VoxelType::U16,
            _ => VoxelType::F32,
        }
    }
}

/// Samples of one box in the array's own type, x fastest.
enum Buf {
    U8(Vec<u8>),
    I8(Vec<i8>),
    U16(Vec<u16>),
    I16(Vec<i16>),
    U32(Vec<u32>),
    I32(Vec<i32>),
    U64(Vec<u64>),
    I64(Vec<i64>),
    F32(Vec<f32>),
    F64(Vec<f64>),
}

/// Calls `$body` with `$v` bound to the vector of a [`Buf`] whatever its type.
macro_rules! with_buf {
    ($buf:expr, $v:ident => $body:expr) => {
        match $buf {
            Buf::U8($v) => $body,
            Buf::I8($v) => $body,
            Buf::U16($v) => $body,
            Buf::I16($v) => $body,
            Buf::U32($v) => $body,
            Buf::I32($v) => $body,
            Buf::U64($v) => $body,
            Buf::I64($v) => $body,
            Buf::F32($v) => $body,
            Buf::F64($v) => $body,
        }
    };
}

/// A level of the image, as listed by [`ZarrSource::levels`].
#[derive(Clone, Debug, PartialEq)]
pub struct LevelInfo {
    /// The array path inside the hierarchy.
    pub path: String,
    /// Samples per volume axis (x, y, z).
    pub dims: [usize; 3],
    /// Bytes per sample in the file.
    pub sample_bytes: usize,
}

/// One resolution level of an OME-Zarr image (or a plain Zarr array), read chunk by
/// chunk. Opened by [`super::open`].
pub struct ZarrSource {
    pub(super) array: Array<Store>,
    pub(super) location: Location,
    pub(super) level: usize,
    pub(super) levels: Vec<LevelInfo>,
    pub(super) map: AxisMap,
    pub(super) dims: [usize; 3],
    pub(super) chunk: [usize; 3],
    pub(super) native: Native,
    pub(super) world: DMat4,
    pub(super) identity: String,
    pub(super) notes: Vec<String>,
}

impl std::fmt::Debug for ZarrSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZarrSource")
            .field("location", &self.location)
            .field("level", &self.level)
            .field("dims", &self.dims)
            .field("chunk", &self.chunk)
            .field("native", &self.native)
            .finish()
    }
}

/// The array's read granularity (chunk, or inner chunk when sharded) per array axis.
pub(super) fn read_chunk_shape(
    array: &Array<Store>,
    loc: &Location,
    key: &str,
) -> Result<Vec<u64>> {
    if let ArrayMetadata::V3(m) = array.metadata()
        && m.chunk_grid.name() != "regular"
    {
        return Err(Error::format(
            loc.of_key(key),
            "chunk_grid",
            format!(
                "chunk grid `{}` is not supported; expected `regular`",
                m.chunk_grid.name()
            ),
        ));
    }
    let shape = if array.is_sharded() {
        array.effective_subchunk_shape()
    } else {
        None
    };
    let shape = match shape {
        Some(s) => s.iter().map(|n| n.get()).collect(),
        None => array
            .chunk_shape(&vec![0; array.dimensionality()])
            .map_err(|e| Error::format(loc.of_key(key), "chunk_grid", e.to_string()))?
            .iter()
            .map(|n| n.get())
            .collect(),
    };
    Ok(shape)
}

impl ZarrSource {
    /// The levels of the image, finest first.
    pub fn levels(&self) -> &[LevelInfo] {
        &self.levels
    }

    /// The level this source reads (an index into [`Self::levels`]).
    pub fn level(&self) -> usize {
        self.level
    }

    /// The array's own sample type.
    pub fn native_type(&self) -> Native {
        self.native
    }

    /// Remarks for the user: dropped axes, conversions, the level chosen.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// The array's chunk (or inner chunk) holding sample `lo`, as its store key (for
    /// messages).
    fn key_of(&self, lo: [usize; 3]) -> String {
        let grid = self.array.chunk_grid_shape().to_vec();
        let shape = read_chunk_shape(&self.array, &self.location, "").unwrap_or_default();
        let outer = self
            .array
            .chunk_shape(&vec![0; grid.len()])
            .map(|s| s.iter().map(|n| n.get()).collect::<Vec<u64>>())
            .unwrap_or(shape);
        let idx: Vec<u64> = (0..grid.len())
            .map(|d| match self.map.roles[d] {
                Role::Space(a) => lo[a] as u64 / outer[d].max(1),
                Role::Fixed => 0,
            })
            .collect();
        self.array.chunk_key(&idx).as_str().to_string()
    }

    fn subset(&self, lo: [usize; 3], size: [usize; 3]) -> (ArraySubset, Vec<usize>) {
        let mut ranges = Vec::with_capacity(self.map.roles.len());
        let mut ext = Vec::with_capacity(self.map.roles.len());
        for r in &self.map.roles {
            match *r {
                Role::Space(a) => {
                    ranges.push(lo[a] as u64..(lo[a] + size[a]) as u64);
                    ext.push(size[a]);
                }
                Role::Fixed => {
                    ranges.push(0..1);
                    ext.push(1);
                }
            }
        }
        (ArraySubset::new_with_ranges(&ranges), ext)
    }

    /// The samples of box (lo, size) in the array's own type, x fastest.
    fn read_box(&self, lo: [usize; 3], size: [usize; 3]) -> Result<Buf> {
        let (subset, ext) = self.subset(lo, size);
        let fail = |e: zarrs::array::ArrayError| {
            Error::format(
                self.location.path(),
                format!("chunk {}", self.key_of(lo)),
                format!(
                    "reading samples {lo:?}+{size:?} (x, y, z) from {}: {e}",
                    self.location.of_key(&self.key_of(lo))
                ),
            )
        };
        let n: usize = size.iter().product();
        macro_rules! get {
            ($t:ty, $v:ident) => {{
                let v: Vec<$t> = self.array.retrieve_array_subset(&subset).map_err(fail)?;
                if v.len() != n {
                    return Err(Error::format(
                        self.location.path(),
                        format!("chunk {}", self.key_of(lo)),
                        format!("{} samples decoded for a box of {n}", v.len()),
                    ));
                }
                Buf::$v(self.to_xyz(v, &ext, size))
            }};
        }
        Ok(match self.native {
            Native::U8 => get!(u8, U8),
            Native::I8 => get!(i8, I8),
            Native::U16 => get!(u16, U16),
            Native::I16 => get!(i16, I16),
            Native::U32 => get!(u32, U32),
            Native::I32 => get!(i32, I32),
            Native::U64 => get!(u64, U64),
            Native::I64 => get!(i64, I64),
            Native::F32 => get!(f32, F32),
            Native::F64 => get!(f64, F64),
        })
    }

    /// Reorders C-order samples of array extents `ext` into x-fastest order.
    fn to_xyz<T: Copy>(&self, v: Vec<T>, ext: &[usize], size: [usize; 3]) -> Vec<T> {
        let mut stride = vec![1usize; ext.len()];
        for d in (0..ext.len().saturating_sub(1)).rev() {
            stride[d] = stride[d + 1] * ext[d + 1];
        }
        let s = self.map.array_axis.map(|d| stride[d]);
        if s == [1, size[0], size[0] * size[1]] {
            return v;
        }
        let mut out = Vec::with_capacity(v.len());
        for z in 0..size[2] {
            for y in 0..size[1] {
                let base = y * s[1] + z * s[2];
                out.extend((0..size[0]).map(|x| v[base + x * s[0]]));
            }
        }
        out
    }

    fn check_chunk(&self, chunk: [usize; 3]) -> Result<()> {
        let grid = self.chunk_grid();
        if (0..3).any(|a| chunk[a] >= grid[a]) {
            return Err(Error::invalid(
                "chunk",
                format!(
                    "chunk {chunk:?} of {} is outside its chunk grid {grid:?}",
                    self.describe()
                ),
            ));
        }
        Ok(())
    }

    /// The memory a whole-volume read of this level needs (samples in the file's type,
    /// their stored copy when it differs, and what the caller plans for the volume).
    pub fn whole_read_estimate(&self) -> budget::Estimate {
        estimate(self.dims, self.native)
    }

    /// Reads the whole level into a [`Volume`]: chunks decode in parallel (rows of
    /// chunks over the thread pool; zarrs parallelises inside a chunk too), `progress`
    /// is called with (chunks done, chunks in all). Refused before allocating when it
    /// does not fit [`budget`]. Any failure fails the whole read: nothing half-loaded is
    /// returned. The file's type maps to storage as every reader's does
    /// ([`decode::to_storage`]).
    pub fn read_volume(&self, progress: &(dyn Fn(u64, u64) + Sync)) -> Result<Loaded> {
        let dims = self.dims;
        let count = validate_dims(dims)
            .map_err(|e| Error::format(self.location.path(), "shape", e.to_string()))?;
        let what = format!(
            "loading {}x{}x{} samples of {}",
            dims[0],
            dims[1],
            dims[2],
            self.describe()
        );
        self.whole_read_estimate()
            .check(&what)
            .map_err(|e| Error::format(self.location.path(), "level", e.to_string()))?;
        let count = count as usize;
        let grid = self.chunk_grid();
        let total = (grid[0] * grid[1] * grid[2]) as u64;
        let done = AtomicU64::new(0);
        progress(0, total);
        let slab = dims[0] * dims[1] * self.chunk[2];
        macro_rules! fill {
            ($t:ty, $v:ident) => {{
                let mut out: Vec<$t> = budget::try_vec(count, <$t>::default(), &what)?;
                out.par_chunks_mut(slab)
                    .enumerate()
                    .try_for_each(|(cz, dst)| -> Result<()> {
                        for cy in 0..grid[1] {
                            for cx in 0..grid[0] {
                                let (lo, size) = self.chunk_box([cx, cy, cz]);
                                let Buf::$v(src) = self.read_box(lo, size)? else {
                                    unreachable!("read_box returns the native type")
                                };
                                for z in 0..size[2] {
                                    for y in 0..size[1] {
                                        let d = lo[0] + dims[0] * (lo[1] + y + dims[1] * z);
                                        let s = size[0] * (y + size[1] * z);
                                        dst[d..d + size[0]].copy_from_slice(&src[s..s + size[0]]);
                                    }
                                }
                                progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                            }
                        }
                        Ok(())
                    })?;
                out
            }};
        }
        let mut notes = Vec::new();
        let samples = match self.native {
            Native::U8 => Samples::U8(fill!(u8, U8)),
            Native::I8 => Samples::I8(fill!(i8, I8)),
            Native::U16 => Samples::U16(fill!(u16, U16)),
            Native::I16 => Samples::I16(fill!(i16, I16)),
            Native::U32 => Samples::U32(fill!(u32, U32)),
            Native::I32 => Samples::I32(fill!(i32, I32)),
            Native::U64 => {
                notes.push("u64 samples read as f64".to_string());
                Samples::F64(fill!(u64, U64).into_iter().map(|x| x as f64).collect())
            }
            Native::I64 => {
                notes.push("i64 samples read as f64".to_string());
                Samples::F64(fill!(i64, I64).into_iter().map(|x| x as f64).collect())
            }
            Native::F32 => Samples::F32(fill!(f32, F32)),
            Native::F64 => Samples::F64(fill!(f64, F64)),
        };
        let data = decode::to_storage(samples, &mut notes);
        let spacing = crate::core::world::column_lengths(&self.world).map(|l| l as f32);
        let mut v = Volume::new(dims, spacing, data)
            .map_err(|e| Error::format(self.location.path(), "data", e.to_string()))?;
        v.set_world_from_voxel(self.world).map_err(|e| {
            Error::format(
                self.location.path(),
                "coordinateTransformations",
                e.to_string(),
            )
        })?;
        let mut all = self.notes.clone();
        all.extend(notes);
        Ok((v, all))
    }
}

/// The whole-read estimate for `dims` samples of `native` type.
pub(super) fn estimate(dims: [usize; 3], native: Native) -> budget::Estimate {
    let count = dims.iter().map(|&n| n as u64).product::<u64>();
    let mut e = budget::Estimate::default().with("samples", count * native.size() as u64);
    if !matches!(native, Native::U8 | Native::U16 | Native::F32) {
        e = e.with("converted samples", count * 4);
    }
    e.and(budget::planned(dims))
}

/// Chunk reads map NaN to 0 and ±Inf to ±f32::MAX (chunks are converted alone, so the
/// whole-volume rule, NaN → the smallest finite sample, cannot apply).
fn finite(x: f32) -> f32 {
    if x.is_nan() {
        0.0
    } else {
        x.clamp(f32::MIN, f32::MAX)
    }
}

impl ChunkSource for ZarrSource {
    fn dims(&self) -> [usize; 3] {
        self.dims
    }

    fn chunk_shape(&self) -> [usize; 3] {
        self.chunk
    }

    fn voxel_type(&self) -> VoxelType {
        self.native.chunk_type()
    }

    fn world_from_voxel(&self) -> DMat4 {
        self.world
    }

    fn identity(&self) -> String {
        self.identity.clone()
    }

    fn describe(&self) -> String {
        let path = &self.levels[self.level].path;
        if path.is_empty() {
            self.location.describe()
        } else {
            format!(
                "{} (level {}: {path})",
                self.location.describe(),
                self.level
            )
        }
    }

    // The macro's arms include f32, where `as f32` is a no-op.
    #[allow(clippy::unnecessary_cast)]
    fn read_chunk(&self, chunk: [usize; 3]) -> Result<VoxelData> {
        self.check_chunk(chunk)?;
        let (lo, size) = self.chunk_box(chunk);
        Ok(match self.read_box(lo, size)? {
            Buf::U8(v) => VoxelData::U8(v),
            Buf::U16(v) => VoxelData::U16(v),
            Buf::F32(mut v) => {
                v.iter_mut().for_each(|x| *x = finite(*x));
                VoxelData::F32(v)
            }
            Buf::F64(v) => VoxelData::F32(v.into_iter().map(|x| finite(x as f32)).collect()),
            other => {
                with_buf!(other, v => VoxelData::F32(v.into_iter().map(|x| x as f32).collect()))
            }
        })
    }
}

/// The source for `array`, level `level` of the image whose levels are `levels`.
/// Used by [`super::open`].
#[allow(clippy::too_many_arguments)]
pub(super) fn build(
    array: Array<Store>,
    location: Location,
    key: &str,
    level: usize,
    levels: Vec<LevelInfo>,
    map: AxisMap,
    world: DMat4,
    identity: String,
    notes: Vec<String>,
) -> Result<ZarrSource> {
    let native = Native::of(&array).ok_or_else(|| {
        Error::format(
            location.of_key(key),
            "data_type",
            format!(
                "data type `{}` is not supported; expected an integer or float type",
                array.data_type()
            ),
        )
    })?;
    let shape = array.shape().to_vec();
    let chunk_a = read_chunk_shape(&array, &location, key)?;
    let dims = map.array_axis.map(|d| shape[d] as usize);
    let chunk = map.array_axis.map(|d| chunk_a[d] as usize);
    Ok(ZarrSource {
        array,
        location,
        level,
        levels,
        map,
        dims,
        chunk,
        native,
        world,
        identity,
        notes,
    })
}

#[allow(dead_code)]
fn assert_send_sync() {
    fn is<T: Send + Sync>() {}
    is::<ZarrSource>();
}

/// Pseudo-use of the macro so a type without a branch does not warn.
#[allow(dead_code)]
fn buf_len(b: &Buf) -> usize {
    with_buf!(b, v => v.len())
}
