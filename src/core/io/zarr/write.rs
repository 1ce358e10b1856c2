//! Writing OME-NGFF 0.5 (Zarr v3): a pyramid of 2× levels, each in cubic chunks
//! compressed with zstd, streamed from any [`ChunkSource`] without holding a level.
//!
//! Level 0 is written one row of output chunks at a time (a box one chunk high and
//! deep, the full width): the source chunks it touches are read in parallel, and
//! those that reach into later rows stay in a small cache, so each source chunk is
//! decoded once while the cache fits. Level k+1 is read back from level k on disk
//! through [`ZarrSource`] and reduced 2×2×2 per output chunk, so a level is never
//! held either. Chunks that are all zero (the fill value) are not stored (Zarr reads
//! a missing chunk as the fill value): sparse volumes stay small.
//!
//! The hierarchy is built in a hidden sibling directory and renamed onto the final
//! name at the end, so a failed or interrupted write never leaves a half-written
//! image under that name.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use glam::DMat4;
use rayon::prelude::*;
use serde_json::json;
use zarrs::array::codec::ZstdCodec;
use zarrs::array::{Array, ArrayBuilder, data_type};

use super::Level;
use crate::core::chunked::ChunkSource;
use crate::core::error::{Error, Result};
use crate::core::volume::{VoxelData, VoxelType, validate_dims};

/// How a coarser level's sample is made from its 2×2×2 finer samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Downsample {
    /// The mean (rounded for integer types): the usual image pyramid.
    #[default]
    Mean,
    /// The maximum: keeps small bright structures visible in coarse levels.
    Max,
}

/// Options of [`write_ome_zarr`].
#[derive(Clone)]
pub struct WriteOptions {
    /// Samples per chunk and axis (cubic chunks).
    pub chunk: usize,
    /// zstd compression level (1..=22; 3 is zstd's default).
    pub zstd_level: i32,
    /// At most this many levels (level 0 included); 0: until one chunk holds the
    /// level or an axis would drop below 2 samples.
    pub max_levels: usize,
    pub downsample: Downsample,
    /// Called with (chunks done, chunks in all levels) as chunks are written.
    pub progress: Option<Arc<dyn Fn(u64, u64) + Send + Sync>>,
    /// The image name in the metadata.
    pub name: Option<String>,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            chunk: 64,
            zstd_level: 3,
            max_levels: 0,
            downsample: Downsample::Mean,
            progress: None,
            name: None,
        }
    }
}

impl std::fmt::Debug for WriteOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WriteOptions")
            .field("chunk", &self.chunk)
            .field("zstd_level", &self.zstd_level)
            .field("max_levels", &self.max_levels)
            .field("downsample", &self.downsample)
            .finish()
    }
}

/// What [`write_ome_zarr`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct Written {
    /// Samples per axis (x, y, z) of each level, finest first.
    pub levels: Vec<[usize; 3]>,
    /// Chunks stored (all-zero chunks are skipped) and chunks in all.
    pub chunks_stored: u64,
    pub chunks_total: u64,
    /// What the format could not keep (a rotation, a mirror).
    pub notes: Vec<String>,
}

/// The dims of each level: 2× per axis (rounding up) while the level is larger than
/// one chunk and every axis keeps at least 2 samples.
pub fn level_dims(dims: [usize; 3], chunk: usize, max_levels: usize) -> Vec<[usize; 3]> {
    let mut out = vec![dims];
    loop {
        let cur = *out.last().unwrap_or(&dims);
        let next = cur.map(|n| n.div_ceil(2));
        if cur.iter().all(|&n| n <= chunk)
            || next.iter().any(|&n| n < 2)
            || (max_levels > 0 && out.len() >= max_levels)
        {
            return out;
        }
        out.push(next);
    }
}

fn zarr_type(t: VoxelType) -> zarrs::array::DataType {
    match t {
        VoxelType::U8 => data_type::uint8(),
        VoxelType::U16 => data_type::uint16(),
        VoxelType::F32 => data_type::float32(),
    }
}

/// A hidden sibling of `path` for building the image (`.NAME.partial-PID`).
fn sibling(path: &Path, tag: &str) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "image.ome.zarr".into());
    path.with_file_name(format!(".{name}.{tag}-{}", std::process::id()))
}

/// True when `dir` looks like a Zarr hierarchy we may replace.
fn is_zarr_dir(dir: &Path) -> bool {
    ["zarr.json", ".zgroup", ".zattrs", ".zarray"]
        .iter()
        .any(|f| dir.join(f).is_file())
}

/// Writes `src` as an OME-NGFF 0.5 image at `path` (a directory; an existing Zarr
/// hierarchy there is replaced at the end, anything else there is refused). Reads
/// `src` chunk by chunk; memory stays at about one row of chunks per level.
pub fn write_ome_zarr(src: &dyn ChunkSource, path: &Path, opts: &WriteOptions) -> Result<Written> {
    let dims = src.dims();
    validate_dims(dims).map_err(|e| Error::invalid("dims", format!("{}: {e}", src.describe())))?;
    if !(8..=1024).contains(&opts.chunk) {
        return Err(Error::invalid(
            "chunk",
            format!("{}: chunk edge must lie in 8..=1024", opts.chunk),
        ));
    }
    if path.exists() && !(path.is_dir() && is_zarr_dir(path)) {
        return Err(Error::format(
            path,
            "out",
            "exists and is not a Zarr hierarchy; refusing to replace it",
        ));
    }
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    let tmp = sibling(path, "partial");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let result = write_into(src, &tmp, opts);
    let written = match result {
        Ok(w) => w,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    // Swap into place: the old hierarchy (if any) is moved aside first and removed
    // only once the new one has its name.
    let old = sibling(path, "old");
    let had_old = path.exists();
    if had_old {
        std::fs::rename(path, &old).map_err(|e| {
            let _ = std::fs::remove_dir_all(&tmp);
            Error::io(path, e)
        })?;
    }
    if let Err(e) = std::fs::rename(&tmp, path) {
        if had_old {
            let _ = std::fs::rename(&old, path);
        }
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(Error::io(path, e));
    }
    if had_old {
        std::fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
    }
    Ok(written)
}

/// The scale and translation (x, y, z) of `m`, and what OME-NGFF 0.5 cannot hold.
fn scale_translation(m: &DMat4) -> ([f64; 3], [f64; 3], Vec<String>) {
    let scale = crate::core::world::column_lengths(m);
    let origin = m.w_axis.truncate().to_array();
    let mut notes = Vec::new();
    let diag = [m.x_axis.x, m.y_axis.y, m.z_axis.z];
    let off = [
        m.x_axis.y, m.x_axis.z, m.y_axis.x, m.y_axis.z, m.z_axis.x, m.z_axis.y,
    ];
    if off.iter().any(|&v| v != 0.0) {
        notes.push(format!(
            "world_from_voxel {} has a rotation or shear, which OME-NGFF 0.5 cannot \
             store: wrote the spacing {scale:?} and origin {origin:?} only",
            crate::core::world::format_rows(m)
        ));
    } else if diag.iter().any(|&d| d < 0.0) {
        notes.push(format!(
            "world_from_voxel {} mirrors an axis, which OME-NGFF 0.5 scales cannot \
             store: wrote positive spacing {scale:?}",
            crate::core::world::format_rows(m)
        ));
    }
    (scale, origin, notes)
}

fn write_into(src: &dyn ChunkSource, dir: &Path, opts: &WriteOptions) -> Result<Written> {
    let dims = src.dims();
    let c = opts.chunk;
    let levels = level_dims(dims, c, opts.max_levels);
    let (scale0, origin0, notes) = scale_translation(&src.world_from_voxel());
    let zyx = |v: [f64; 3]| json!([v[2], v[1], v[0]]);
    let datasets: Vec<serde_json::Value> = (0..levels.len())
        .map(|k| {
            let f = (1u64 << k) as f64;
            // A coarse sample is centred on the 2^k fine samples it summarises.
            let s = scale0.map(|s| s * f);
            let t: [f64; 3] = std::array::from_fn(|a| origin0[a] + (f - 1.0) / 2.0 * scale0[a]);
            json!({"path": k.to_string(), "coordinateTransformations": [
                {"type": "scale", "scale": zyx(s)},
                {"type": "translation", "translation": zyx(t)}]})
        })
        .collect();
    let mut ms = json!({
        "axes": [{"name": "z", "type": "space"}, {"name": "y", "type": "space"},
                 {"name": "x", "type": "space"}],
        "datasets": datasets,
        "type": match opts.downsample { Downsample::Mean => "mean", Downsample::Max => "max" },
        "metadata": {"method": "sparsevol 2x2x2 block reduction", "version": env!("CARGO_PKG_VERSION")},
    });
    if let Some(n) = &opts.name {
        ms["name"] = json!(n);
    }
    let group = json!({"zarr_format": 3, "node_type": "group",
        "attributes": {"ome": {"version": "0.5", "multiscales": [ms]}}});
    let group_file = dir.join("zarr.json");
    std::fs::write(
        &group_file,
        serde_json::to_vec_pretty(&group).unwrap_or_default(),
    )
    .map_err(|e| Error::io(&group_file, e))?;
    let store = Arc::new(
        zarrs::filesystem::FilesystemStore::new(dir)
            .map_err(|e| Error::format(dir, "out", format!("cannot create the store: {e}")))?,
    );
    // Every level's metadata first, so that level k reads back as an OME image.
    let mut arrays = Vec::with_capacity(levels.len());
    for (k, d) in levels.iter().enumerate() {
        let array = ArrayBuilder::new(
            vec![d[2] as u64, d[1] as u64, d[0] as u64],
            vec![c as u64; 3],
            zarr_type(src.voxel_type()),
            fill_zero(src.voxel_type()),
        )
        .bytes_to_bytes_codecs(vec![Arc::new(ZstdCodec::new(opts.zstd_level, false))])
        .dimension_names(Some(["z", "y", "x"]))
        .build(store.clone(), &format!("/{k}"))
        .map_err(|e| Error::format(dir.join(k.to_string()), "zarr.json", e.to_string()))?;
        array
            .store_metadata()
            .map_err(|e| Error::format(dir.join(k.to_string()), "zarr.json", e.to_string()))?;
        arrays.push(array);
    }
    let total: u64 = levels
        .iter()
        .map(|d| d.iter().map(|&n| n.div_ceil(c) as u64).product::<u64>())
        .sum();
    let counter = Progress {
        done: AtomicU64::new(0),
        stored: AtomicU64::new(0),
        total,
        report: opts.progress.clone(),
    };
    write_level(&arrays[0], src, c, dir, &counter)?;
    for (k, array) in arrays.iter().enumerate().skip(1) {
        let finer = super::open(&dir.to_string_lossy(), Level::Index(k - 1))?;
        let down = Half::new(&finer, c, opts.downsample);
        write_level(array, &down, c, dir, &counter)?;
    }
    Ok(Written {
        levels,
        chunks_stored: counter.stored.load(Ordering::Relaxed),
        chunks_total: total,
        notes,
    })
}

fn fill_zero(t: VoxelType) -> zarrs::array::FillValue {
    match t {
        VoxelType::U8 => 0u8.into(),
        VoxelType::U16 => 0u16.into(),
        VoxelType::F32 => 0f32.into(),
    }
}

struct Progress {
    done: AtomicU64,
    stored: AtomicU64,
    total: u64,
    report: Option<Arc<dyn Fn(u64, u64) + Send + Sync>>,
}

impl Progress {
    fn tick(&self, stored: bool) {
        let d = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        if stored {
            self.stored.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(r) = &self.report {
            r(d, self.total);
        }
    }
}

/// Writes `src` (same dims as `array`) into `array`, one row of chunks at a time.
fn write_level(
    array: &Array<zarrs::filesystem::FilesystemStore>,
    src: &dyn ChunkSource,
    c: usize,
    dir: &Path,
    progress: &Progress,
) -> Result<()> {
    let dims = src.dims();
    let grid = dims.map(|n| n.div_ceil(c));
    let mut cache = Cache::new(cache_cap());
    for oz in 0..grid[2] {
        for oy in 0..grid[1] {
            let lo = [0, oy * c, oz * c];
            let size = [dims[0], c.min(dims[1] - lo[1]), c.min(dims[2] - lo[2])];
            let row = read_region(src, lo, size, Some(&mut cache))?;
            // Rows still to come after this one, for the cache.
            let (ny, nz) = if oy + 1 < grid[1] {
                (oy + 1, oz)
            } else {
                (0, oz + 1)
            };
            cache.retain_for(ny * c, nz * c, c);
            (0..grid[0])
                .into_par_iter()
                .try_for_each(|ox| -> Result<()> {
                    let x0 = ox * c;
                    let w = c.min(dims[0] - x0);
                    let stored =
                        store_chunk(array, &row, size, [x0, w], c, [oz, oy, ox]).map_err(|e| {
                            Error::format(
                                dir,
                                format!(
                                    "chunk {}",
                                    array.chunk_key(&[oz as u64, oy as u64, ox as u64])
                                ),
                                format!("writing from {}: {e}", src.describe()),
                            )
                        })?;
                    progress.tick(stored);
                    Ok(())
                })?;
        }
    }
    Ok(())
}

/// Stores output chunk (oz, oy, ox) cut from `row` (a box of `size`, x from 0): the
/// x range `xs` = (start, width), padded with zeros to the full chunk. Returns whether
/// anything was stored (all-zero chunks are not).
fn store_chunk(
    array: &Array<zarrs::filesystem::FilesystemStore>,
    row: &VoxelData,
    size: [usize; 3],
    xs: [usize; 2],
    c: usize,
    idx: [usize; 3],
) -> std::result::Result<bool, zarrs::array::ArrayError> {
    fn cut<T: Copy + Default + PartialEq>(
        src: &[T],
        size: [usize; 3],
        xs: [usize; 2],
        c: usize,
    ) -> Option<Vec<T>> {
        let mut out = vec![T::default(); c * c * c];
        let mut any = false;
        for z in 0..size[2] {
            for y in 0..size[1] {
                let s = xs[0] + size[0] * (y + size[1] * z);
                let d = c * (y + c * z);
                let run = &src[s..s + xs[1]];
                any |= run.iter().any(|v| *v != T::default());
                out[d..d + xs[1]].copy_from_slice(run);
            }
        }
        any.then_some(out)
    }
    let at = [idx[0] as u64, idx[1] as u64, idx[2] as u64];
    let data = match row {
        VoxelData::U8(v) => cut(v, size, xs, c).map(|d| array.store_chunk(&at, d)),
        VoxelData::U16(v) => cut(v, size, xs, c).map(|d| array.store_chunk(&at, d)),
        VoxelData::F32(v) => cut(v, size, xs, c).map(|d| array.store_chunk(&at, d)),
    };
    match data {
        Some(r) => r.map(|()| true),
        None => Ok(false),
    }
}

/// Bytes of source chunks kept between rows: a quarter of the memory available, at
/// most 1 GiB.
fn cache_cap() -> u64 {
    (crate::core::budget::available().bytes / 4).min(1 << 30)
}

/// A cached source chunk: its samples and its box (first sample, extent).
type Cached = (Arc<VoxelData>, [usize; 3], [usize; 3]);

/// Source chunks that later rows still need.
struct Cache {
    chunks: HashMap<[usize; 3], Cached>,
    bytes: u64,
    cap: u64,
}

impl Cache {
    fn new(cap: u64) -> Self {
        Cache {
            chunks: HashMap::new(),
            bytes: 0,
            cap,
        }
    }

    /// Keeps the chunks that a row at (y0, z0) or later (rows of height `c`, y
    /// fastest) still touches.
    fn retain_for(&mut self, y0: usize, z0: usize, c: usize) {
        let mut freed = 0;
        self.chunks.retain(|_, (data, lo, size)| {
            let (yhi, zhi) = (lo[1] + size[1], lo[2] + size[2]);
            let keep = zhi > z0 && (zhi > z0 + c || yhi > y0);
            if !keep {
                freed += data.len() as u64 * data.voxel_type().size() as u64;
            }
            keep
        });
        self.bytes -= freed;
    }
}

/// Reads box (lo, size) of `src` from the chunks it touches (in parallel), through
/// `cache` when given.
fn read_region(
    src: &dyn ChunkSource,
    lo: [usize; 3],
    size: [usize; 3],
    cache: Option<&mut Cache>,
) -> Result<VoxelData> {
    let cs = src.chunk_shape();
    let first: [usize; 3] = std::array::from_fn(|a| lo[a] / cs[a]);
    let last: [usize; 3] = std::array::from_fn(|a| (lo[a] + size[a] - 1) / cs[a]);
    let mut wanted = Vec::new();
    for z in first[2]..=last[2] {
        for y in first[1]..=last[1] {
            for x in first[0]..=last[0] {
                wanted.push([x, y, z]);
            }
        }
    }
    let (cached, missing): (Vec<_>, Vec<_>) = wanted
        .into_iter()
        .partition(|k| cache.as_ref().is_some_and(|c| c.chunks.contains_key(k)));
    let fresh: Vec<([usize; 3], Arc<VoxelData>)> = missing
        .into_par_iter()
        .map(|k| src.read_chunk(k).map(|d| (k, Arc::new(d))))
        .collect::<Result<_>>()?;
    let n: usize = size.iter().product();
    let mut out = match src.voxel_type() {
        VoxelType::U8 => VoxelData::U8(crate::core::budget::try_vec(n, 0, "a row of chunks")?),
        VoxelType::U16 => VoxelData::U16(crate::core::budget::try_vec(n, 0, "a row of chunks")?),
        VoxelType::F32 => VoxelData::F32(crate::core::budget::try_vec(n, 0.0, "a row of chunks")?),
    };
    let mut place = |k: [usize; 3], data: &VoxelData| -> Result<()> {
        let (clo, csize) = src.chunk_box(k);
        if data.len() != csize.iter().product::<usize>() || data.voxel_type() != src.voxel_type() {
            return Err(Error::invalid(
                "chunk",
                format!(
                    "chunk {k:?} of {} has {} {} samples; expected {} {}",
                    src.describe(),
                    data.len(),
                    data.voxel_type(),
                    csize.iter().product::<usize>(),
                    src.voxel_type()
                ),
            ));
        }
        copy_box(data, clo, csize, &mut out, lo, size);
        Ok(())
    };
    if let Some(c) = cache.as_deref() {
        for k in &cached {
            let (d, _, _) = &c.chunks[k];
            place(*k, d)?;
        }
    }
    for (k, d) in &fresh {
        place(*k, d)?;
    }
    if let Some(c) = cache {
        let region_hi = [lo[1] + size[1], lo[2] + size[2]];
        for (k, d) in fresh {
            let (clo, csize) = src.chunk_box(k);
            // Only chunks that reach past this row are worth keeping.
            let later = clo[1] + csize[1] > region_hi[0] || clo[2] + csize[2] > region_hi[1];
            let bytes = d.len() as u64 * d.voxel_type().size() as u64;
            if later && c.bytes + bytes <= c.cap {
                c.bytes += bytes;
                c.chunks.insert(k, (d, clo, csize));
            }
        }
    }
    Ok(out)
}

/// Copies the intersection of box (slo, ssize) holding `src` into box (dlo, dsize)
/// holding `dst` (both x fastest, same type).
fn copy_box(
    src: &VoxelData,
    slo: [usize; 3],
    ssize: [usize; 3],
    dst: &mut VoxelData,
    dlo: [usize; 3],
    dsize: [usize; 3],
) {
    let lo: [usize; 3] = std::array::from_fn(|a| slo[a].max(dlo[a]));
    let hi: [usize; 3] = std::array::from_fn(|a| (slo[a] + ssize[a]).min(dlo[a] + dsize[a]));
    if (0..3).any(|a| lo[a] >= hi[a]) {
        return;
    }
    #[allow(clippy::too_many_arguments)]
    fn go<T: Copy>(
        s: &[T],
        d: &mut [T],
        slo: [usize; 3],
        ssize: [usize; 3],
        dlo: [usize; 3],
        dsize: [usize; 3],
        lo: [usize; 3],
        hi: [usize; 3],
    ) {
        let w = hi[0] - lo[0];
        for z in lo[2]..hi[2] {
            for y in lo[1]..hi[1] {
                let si = (lo[0] - slo[0]) + ssize[0] * ((y - slo[1]) + ssize[1] * (z - slo[2]));
                let di = (lo[0] - dlo[0]) + dsize[0] * ((y - dlo[1]) + dsize[1] * (z - dlo[2]));
                d[di..di + w].copy_from_slice(&s[si..si + w]);
            }
        }
    }
    match (src, dst) {
        (VoxelData::U8(s), VoxelData::U8(d)) => go(s, d, slo, ssize, dlo, dsize, lo, hi),
        (VoxelData::U16(s), VoxelData::U16(d)) => go(s, d, slo, ssize, dlo, dsize, lo, hi),
        (VoxelData::F32(s), VoxelData::F32(d)) => go(s, d, slo, ssize, dlo, dsize, lo, hi),
        _ => {}
    }
}

/// A [`ChunkSource`] at half the resolution of another: each sample reduces the 2×2×2
/// block below it (fewer at odd far faces). Its chunks are `c`³, so each reads a
/// (2c)³ box of the finer source.
pub struct Half<'a> {
    finer: &'a dyn ChunkSource,
    dims: [usize; 3],
    chunk: usize,
    mode: Downsample,
}

impl<'a> Half<'a> {
    pub fn new(finer: &'a dyn ChunkSource, chunk: usize, mode: Downsample) -> Self {
        Half {
            finer,
            dims: finer.dims().map(|n| n.div_ceil(2)),
            chunk,
            mode,
        }
    }
}

impl ChunkSource for Half<'_> {
    fn dims(&self) -> [usize; 3] {
        self.dims
    }

    fn chunk_shape(&self) -> [usize; 3] {
        [self.chunk; 3]
    }

    fn voxel_type(&self) -> VoxelType {
        self.finer.voxel_type()
    }

    fn world_from_voxel(&self) -> DMat4 {
        // Coarse index i sits at fine index 2i + 0.5, the centre of its block.
        self.finer.world_from_voxel()
            * DMat4::from_translation(glam::DVec3::splat(0.5))
            * DMat4::from_scale(glam::DVec3::splat(2.0))
    }

    fn identity(&self) -> String {
        format!("half({})", self.finer.identity())
    }

    fn describe(&self) -> String {
        format!("{} reduced 2x", self.finer.describe())
    }

    fn read_chunk(&self, chunk: [usize; 3]) -> Result<VoxelData> {
        let (lo, size) = self.chunk_box(chunk);
        let fd = self.finer.dims();
        let flo = lo.map(|v| v * 2);
        let fsize: [usize; 3] =
            std::array::from_fn(|a| (2 * (lo[a] + size[a])).min(fd[a]) - flo[a]);
        let fine = read_region(self.finer, flo, fsize, None)?;
        Ok(match fine {
            VoxelData::U8(v) => VoxelData::U8(reduce(&v, fsize, size, self.mode, |s, n| {
                ((s + n / 2.0) / n).floor().min(255.0) as u8
            })),
            VoxelData::U16(v) => VoxelData::U16(reduce(&v, fsize, size, self.mode, |s, n| {
                ((s + n / 2.0) / n).floor().min(65535.0) as u16
            })),
            VoxelData::F32(v) => {
                VoxelData::F32(reduce(&v, fsize, size, self.mode, |s, n| (s / n) as f32))
            }
        })
    }
}

/// Reduces 2×2×2 blocks of `fine` (box of `fsize`) to `size` samples; `mean` turns a
/// block's sum and count into a sample.
fn reduce<T: Copy + Into<f64> + PartialOrd>(
    fine: &[T],
    fsize: [usize; 3],
    size: [usize; 3],
    mode: Downsample,
    mean: impl Fn(f64, f64) -> T,
) -> Vec<T> {
    let mut out = Vec::with_capacity(size.iter().product());
    for z in 0..size[2] {
        for y in 0..size[1] {
            for x in 0..size[0] {
                let (mut sum, mut n, mut max) = (0.0f64, 0.0f64, None::<T>);
                for dz in 0..2 {
                    let fz = 2 * z + dz;
                    if fz >= fsize[2] {
                        continue;
                    }
                    for dy in 0..2 {
                        let fy = 2 * y + dy;
                        if fy >= fsize[1] {
                            continue;
                        }
                        for dx in 0..2 {
                            let fx = 2 * x + dx;
                            if fx >= fsize[0] {
                                continue;
                            }
                            let v = fine[fx + fsize[0] * (fy + fsize[1] * fz)];
                            sum += v.into();
                            n += 1.0;
                            if max.is_none_or(|m| v > m) {
                                max = Some(v);
                            }
                        }
                    }
                }
                out.push(match (mode, max) {
                    (Downsample::Max, Some(m)) => m,
                    _ => mean(sum, n.max(1.0)),
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_halve_until_one_chunk() {
        assert_eq!(level_dims([64, 64, 64], 64, 0), vec![[64, 64, 64]]);
        assert_eq!(
            level_dims([300, 130, 5], 64, 0),
            vec![[300, 130, 5], [150, 65, 3], [75, 33, 2]]
        );
        assert_eq!(level_dims([1000, 1000, 1000], 64, 2).len(), 2);
    }

    #[test]
    fn reduce_means_and_maxes_blocks_with_partial_edges() {
        // 3x2x2 fine samples → 2x1x1.
        let fine: Vec<u16> = vec![1, 2, 10, 3, 4, 20, 5, 6, 30, 7, 8, 40];
        let mean = reduce(&fine, [3, 2, 2], [2, 1, 1], Downsample::Mean, |s, n| {
            ((s + n / 2.0) / n).floor() as u16
        });
        // Block 0: 1,2,3,4,5,6,7,8 → 4.5 → 5 (rounded half up); block 1: 10,20,30,40 → 25.
        assert_eq!(mean, vec![5, 25]);
        let max = reduce(&fine, [3, 2, 2], [2, 1, 1], Downsample::Max, |_, _| 0);
        assert_eq!(max, vec![8, 40]);
    }
}
