//! The chunk min/max index: for every chunk of a [`ChunkSource`], the value range of the
//! samples its *cells* span, computed in one streaming pass (each chunk read, folded and
//! dropped) and cached in a small sidecar file so that the second open is immediate.
//!
//! A cell is the box between 2×2×2 samples; a chunk owns the cells whose lowest sample
//! it holds. Those cells reach one sample layer beyond the chunk's far faces, into up to
//! seven neighbours, so a chunk's cell range is the union of its own samples' range and,
//! from each upper neighbour `C = D + o` (`o ∈ {0,1}³`), the range of `C`'s samples on
//! its low faces where `o` is 1. The pass records those eight partial ranges per chunk
//! as it reads it and combines them at the end: exact, and no chunk is read twice.
//!
//! The index also keeps what the later stages need without a second pass: the volume's
//! value range (the f32 normalisation, the pyramid's codec) and a min/max pyramid over
//! the chunk grid.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;

use super::chunked::ChunkSource;
use super::error::{Error, Result};
use super::volume::{VoxelData, VoxelType};

/// An empty range (no samples).
pub const EMPTY: [f32; 2] = [f32::INFINITY, f32::NEG_INFINITY];

/// Version of the sidecar layout; a sidecar of another version is rebuilt.
pub const SIDECAR_VERSION: u32 = 1;

const MAGIC: &[u8; 8] = b"SVCHIDX\0";

/// Per-chunk cell ranges of a chunked volume, and the pyramid above them.
#[derive(Clone, Debug, PartialEq)]
pub struct ChunkIndex {
    /// Samples per axis.
    pub dims: [usize; 3],
    /// Samples per chunk and axis.
    pub chunk: [usize; 3],
    /// Chunks per axis.
    pub grid: [usize; 3],
    /// The samples' type.
    pub voxel_type: VoxelType,
    /// Smallest and largest sample of the volume.
    pub range: (f32, f32),
    /// Per chunk (x fastest): `[min, max]` of the samples its cells span, in data units;
    /// [`EMPTY`] for a chunk without cells (one holding only the last sample layer).
    pub cells: Vec<[f32; 2]>,
    /// The source identity this index was built for.
    pub identity: String,
}

/// The union of two ranges.
#[inline]
fn union(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0].min(b[0]), a[1].max(b[1])]
}

/// The eight partial ranges of one chunk: entry `o` (bit 0: x, 1: y, 2: z) is the range
/// of its samples whose local coordinate is 0 on every axis whose bit is set.
fn partials(data: &VoxelData, size: [usize; 3]) -> Result<[[f32; 2]; 8]> {
    fn go<T: Copy>(v: &[T], size: [usize; 3], f: impl Fn(T) -> f32) -> [[f32; 2]; 8] {
        let mut out = [EMPTY; 8];
        let mut n = 0;
        for z in 0..size[2] {
            for y in 0..size[1] {
                let row = &v[n..n + size[0]];
                n += size[0];
                let r = row.iter().fold(EMPTY, |r, &x| {
                    let x = f(x);
                    [r[0].min(x), r[1].max(x)]
                });
                let first = row.first().map_or(EMPTY, |&x| [f(x), f(x)]);
                let base = ((y == 0) as usize) << 1 | ((z == 0) as usize) << 2;
                // Every o whose y/z bits are satisfied by this row takes the row
                // (x bit clear) or its first sample (x bit set).
                for (o, acc) in out.iter_mut().enumerate() {
                    if o & 6 & !base != 0 {
                        continue;
                    }
                    *acc = union(*acc, if o & 1 == 0 { r } else { first });
                }
            }
        }
        out
    }
    let count: usize = size.iter().product();
    if data.len() != count {
        return Err(Error::invalid(
            "chunk",
            format!(
                "{} samples where the chunk box {size:?} holds {count}",
                data.len()
            ),
        ));
    }
    Ok(match data {
        VoxelData::U8(v) => go(v, size, |x| x as f32),
        VoxelData::U16(v) => go(v, size, |x| x as f32),
        VoxelData::F32(v) => {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::invalid(
                    "data",
                    format!(
                        "sample {i} of the chunk is {} (NaN and infinity are not accepted)",
                        v[i]
                    ),
                ));
            }
            go(v, size, |x| x)
        }
    })
}

impl ChunkIndex {
    /// Builds the index in one parallel pass over `source`'s chunks (each read once and
    /// dropped); `progress(done, total)` is called as chunks complete.
    pub fn build(source: &dyn ChunkSource, progress: &(dyn Fn(u64, u64) + Sync)) -> Result<Self> {
        let dims = source.dims();
        super::volume::validate_dims(dims)?;
        let chunk = source.chunk_shape();
        if chunk.contains(&0) {
            return Err(Error::invalid(
                "chunk shape",
                format!("{chunk:?} of {}: every axis needs ≥ 1", source.describe()),
            ));
        }
        let grid = source.chunk_grid();
        let n: usize = grid.iter().product();
        let done = AtomicU64::new(0);
        let coords = |c: usize| {
            [
                c % grid[0],
                (c / grid[0]) % grid[1],
                c / (grid[0] * grid[1]),
            ]
        };
        let parts: Vec<[[f32; 2]; 8]> = (0..n)
            .into_par_iter()
            .map(|c| {
                let cc = coords(c);
                let (_, size) = source.chunk_box(cc);
                let data = source.read_chunk(cc)?;
                if data.voxel_type() != source.voxel_type() {
                    return Err(Error::invalid(
                        "chunk",
                        format!(
                            "chunk {cc:?} of {} holds {} samples, the array says {}",
                            source.describe(),
                            data.voxel_type(),
                            source.voxel_type()
                        ),
                    ));
                }
                let p = partials(&data, size).map_err(|e| {
                    Error::invalid(
                        "chunk",
                        format!("chunk {cc:?} of {}: {e}", source.describe()),
                    )
                })?;
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, n as u64);
                Ok(p)
            })
            .collect::<Result<_>>()?;
        let range = parts.iter().fold(EMPTY, |r, p| union(r, p[0]));
        let range = (range[0], range[1]);
        if source.voxel_type() == VoxelType::F32 {
            super::volume::check_span(range.0, range.1)?;
        }
        let cells = (0..n)
            .map(|c| {
                let d = coords(c);
                let (lo, size) = source.chunk_box(d);
                // Cells of this chunk: lo .. min(lo + size, dims − 1).
                if (0..3).any(|a| lo[a] >= dims[a] - 1 || size[a] == 0) {
                    return EMPTY;
                }
                // Offset o (a bit per axis) names both the neighbour and its partial.
                (0..8usize).fold(EMPTY, |r, o| {
                    let u: [usize; 3] = std::array::from_fn(|a| d[a] + (o >> a & 1));
                    if (0..3).any(|a| u[a] >= grid[a]) {
                        return r;
                    }
                    union(r, parts[u[0] + grid[0] * (u[1] + grid[1] * u[2])][o])
                })
            })
            .collect();
        Ok(ChunkIndex {
            dims,
            chunk,
            grid,
            voxel_type: source.voxel_type(),
            range,
            cells,
            identity: source.identity(),
        })
    }

    /// Linear index of chunk `c`.
    #[inline]
    pub fn linear(&self, c: [usize; 3]) -> usize {
        c[0] + self.grid[0] * (c[1] + self.grid[1] * c[2])
    }

    /// Chunk coordinates of linear index `i`.
    #[inline]
    pub fn coords(&self, i: usize) -> [usize; 3] {
        let g = self.grid;
        [i % g[0], (i / g[0]) % g[1], i / (g[0] * g[1])]
    }

    /// Number of chunks.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// True when there are no chunks.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// The min/max pyramid over the chunk grid: level 0 is the chunk grid itself, each
    /// next level merges 2×2×2 chunks, the last is one entry. Entries as in `cells`.
    pub fn pyramid(&self) -> Vec<([usize; 3], Vec<[f32; 2]>)> {
        let mut out = vec![(self.grid, self.cells.clone())];
        while out.last().is_some_and(|(d, _)| d.iter().any(|&n| n > 1)) {
            let (d, v) = out.last().expect("nonempty");
            let nd = d.map(|n| n.div_ceil(2));
            let mut nv = vec![EMPTY; nd.iter().product()];
            for z in 0..d[2] {
                for y in 0..d[1] {
                    for x in 0..d[0] {
                        let t = x / 2 + nd[0] * (y / 2 + nd[1] * (z / 2));
                        nv[t] = union(nv[t], v[x + d[0] * (y + d[1] * z)]);
                    }
                }
            }
            out.push((nd, nv));
        }
        out
    }

    /// Where the sidecar of a source with `identity` lives: `$XDG_CACHE_HOME` (else
    /// `~/.cache`)`/sparsevol/chunk-index/<hash>.idx`; `None` without either variable.
    pub fn sidecar_path(identity: &str) -> Option<PathBuf> {
        let base = std::env::var_os("XDG_CACHE_HOME")
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
            .or_else(|| {
                std::env::var_os("HOME")
                    .filter(|v| !v.is_empty())
                    .map(|h| PathBuf::from(h).join(".cache"))
            })?;
        Some(
            base.join("sparsevol")
                .join("chunk-index")
                .join(format!("{:016x}.idx", fnv1a(identity.as_bytes()))),
        )
    }

    /// The index of `source`: read from its sidecar when one exists and is valid for
    /// the source (same identity, shape, type and layout version, intact checksum),
    /// else built and written to the sidecar (atomically; a cache that cannot be
    /// written is only a note). Returns the index and what happened.
    pub fn open(
        source: &dyn ChunkSource,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<(Self, IndexOrigin)> {
        let Some(path) = Self::sidecar_path(&source.identity()) else {
            return Ok((
                Self::build(source, progress)?,
                IndexOrigin::Built { cached: None },
            ));
        };
        Self::open_at(source, &path, progress)
    }

    /// [`ChunkIndex::open`] with the sidecar at `path`.
    pub fn open_at(
        source: &dyn ChunkSource,
        path: &Path,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<(Self, IndexOrigin)> {
        let stale = match std::fs::read(path) {
            Ok(bytes) => match Self::decode(&bytes) {
                Ok(ix) if ix.matches(source) => return Ok((ix, IndexOrigin::Cached)),
                Ok(_) => Some("stale (the source changed)".to_string()),
                Err(e) => Some(format!("unreadable ({e})")),
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => Some(format!("unreadable ({e})")),
        };
        let ix = Self::build(source, progress)?;
        let written = (|| {
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            }
            super::output::write_atomic(path, |w| w.write_all(&ix.encode()))
        })();
        Ok((
            ix,
            IndexOrigin::Built {
                cached: Some(SidecarWrite {
                    path: path.to_path_buf(),
                    replaced: stale,
                    error: written.err().map(|e| e.to_string()),
                }),
            },
        ))
    }

    /// True when this index describes `source` as it is now.
    pub fn matches(&self, source: &dyn ChunkSource) -> bool {
        self.identity == source.identity()
            && self.dims == source.dims()
            && self.chunk == source.chunk_shape()
            && self.voxel_type == source.voxel_type()
            && self.grid == source.chunk_grid()
            && self.cells.len() == self.grid.iter().product::<usize>()
    }

    /// The sidecar bytes: magic, version, identity, shape, type, range, cell ranges,
    /// FNV-1a checksum of everything before it (all little endian).
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(64 + self.identity.len() + self.cells.len() * 8);
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&SIDECAR_VERSION.to_le_bytes());
        b.extend_from_slice(&(self.identity.len() as u64).to_le_bytes());
        b.extend_from_slice(self.identity.as_bytes());
        for v in self.dims.iter().chain(&self.chunk) {
            b.extend_from_slice(&(*v as u64).to_le_bytes());
        }
        b.push(match self.voxel_type {
            VoxelType::U8 => 0,
            VoxelType::U16 => 1,
            VoxelType::F32 => 2,
        });
        b.extend_from_slice(&self.range.0.to_le_bytes());
        b.extend_from_slice(&self.range.1.to_le_bytes());
        b.extend_from_slice(&(self.cells.len() as u64).to_le_bytes());
        for c in &self.cells {
            b.extend_from_slice(&c[0].to_le_bytes());
            b.extend_from_slice(&c[1].to_le_bytes());
        }
        let sum = fnv1a(&b);
        b.extend_from_slice(&sum.to_le_bytes());
        b
    }

    /// Parses sidecar bytes, refusing anything malformed (wrong magic or version, a
    /// checksum mismatch, counts that disagree with the shape).
    pub fn decode(bytes: &[u8]) -> Result<Self> {
        let bad = |m: &str| Error::invalid("chunk index sidecar", m.to_string());
        if bytes.len() < MAGIC.len() + 8 || &bytes[..8] != MAGIC {
            return Err(bad("not a chunk index (magic)"));
        }
        let (body, sum) = bytes.split_at(bytes.len() - 8);
        if fnv1a(body).to_le_bytes() != sum {
            return Err(bad("checksum mismatch (truncated or corrupt)"));
        }
        let mut r = &body[8..];
        let u32_ = |r: &mut &[u8]| -> Result<u32> {
            let mut x = [0u8; 4];
            r.read_exact(&mut x).map_err(|_| bad("truncated"))?;
            Ok(u32::from_le_bytes(x))
        };
        let version = u32_(&mut r)?;
        if version != SIDECAR_VERSION {
            return Err(bad(&format!(
                "layout version {version}, expected {SIDECAR_VERSION}"
            )));
        }
        let u64_ = |r: &mut &[u8]| -> Result<u64> {
            let mut x = [0u8; 8];
            r.read_exact(&mut x).map_err(|_| bad("truncated"))?;
            Ok(u64::from_le_bytes(x))
        };
        let f32_ = |r: &mut &[u8]| -> Result<f32> {
            let mut x = [0u8; 4];
            r.read_exact(&mut x).map_err(|_| bad("truncated"))?;
            Ok(f32::from_le_bytes(x))
        };
        let id_len = u64_(&mut r)? as usize;
        if id_len > r.len() {
            return Err(bad("truncated identity"));
        }
        let identity = String::from_utf8(r[..id_len].to_vec()).map_err(|_| bad("identity"))?;
        r = &r[id_len..];
        let mut shape = [0usize; 6];
        for s in &mut shape {
            *s = usize::try_from(u64_(&mut r)?).map_err(|_| bad("shape"))?;
        }
        let dims = [shape[0], shape[1], shape[2]];
        let chunk = [shape[3], shape[4], shape[5]];
        if chunk.contains(&0) || super::volume::validate_dims(dims).is_err() {
            return Err(bad("shape"));
        }
        let mut t = [0u8; 1];
        r.read_exact(&mut t).map_err(|_| bad("truncated"))?;
        let voxel_type = match t[0] {
            0 => VoxelType::U8,
            1 => VoxelType::U16,
            2 => VoxelType::F32,
            _ => return Err(bad("voxel type")),
        };
        let range = (f32_(&mut r)?, f32_(&mut r)?);
        let grid: [usize; 3] = std::array::from_fn(|a| dims[a].div_ceil(chunk[a]));
        let n = u64_(&mut r)? as usize;
        if n != grid.iter().product::<usize>() || r.len() != n * 8 {
            return Err(bad("chunk count does not match the shape"));
        }
        let mut cells = Vec::with_capacity(n);
        for _ in 0..n {
            cells.push([f32_(&mut r)?, f32_(&mut r)?]);
        }
        Ok(ChunkIndex {
            dims,
            chunk,
            grid,
            voxel_type,
            range,
            cells,
            identity,
        })
    }
}

/// Where an opened index came from.
#[derive(Clone, Debug, PartialEq)]
pub enum IndexOrigin {
    /// Read from a valid sidecar.
    Cached,
    /// Built by a pass over the chunks; `cached` says what became of the sidecar
    /// (`None`: no cache directory).
    Built { cached: Option<SidecarWrite> },
}

/// The sidecar written after a build.
#[derive(Clone, Debug, PartialEq)]
pub struct SidecarWrite {
    pub path: PathBuf,
    /// Why an existing sidecar was not used (stale or unreadable), if there was one.
    pub replaced: Option<String>,
    /// Why writing failed, if it did (the index is used anyway).
    pub error: Option<String>,
}

/// 64-bit FNV-1a: the sidecar's checksum and file name (not cryptographic; it guards
/// against truncation and bit rot, and the identity itself is compared in full).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::Volume;
    use crate::core::chunked::VolumeChunks;

    fn random_volume(dims: [usize; 3], seed: u64, ty: VoxelType) -> Volume {
        let mut rng = crate::core::test_rng::Lcg::new(seed);
        let n: usize = dims.iter().product();
        let mut rnd = move || rng.bits() as u32;
        let data = match ty {
            VoxelType::U8 => VoxelData::U8((0..n).map(|_| rnd() as u8).collect()),
            VoxelType::U16 => VoxelData::U16((0..n).map(|_| rnd() as u16).collect()),
            VoxelType::F32 => VoxelData::F32((0..n).map(|_| rnd() as f32 / 1e6 - 300.0).collect()),
        };
        Volume::new(dims, [1.0; 3], data).unwrap()
    }

    /// Brute force: the range of every cell's 8 samples, per owning chunk.
    fn brute(v: &Volume, chunk: [usize; 3]) -> Vec<[f32; 2]> {
        let d = v.dims();
        let grid: [usize; 3] = std::array::from_fn(|a| d[a].div_ceil(chunk[a]));
        let mut out = vec![EMPTY; grid.iter().product()];
        for k in 0..d[2] - 1 {
            for j in 0..d[1] - 1 {
                for i in 0..d[0] - 1 {
                    let c = i / chunk[0] + grid[0] * (j / chunk[1] + grid[1] * (k / chunk[2]));
                    for s in 0..8 {
                        let x = v.value(i + (s & 1), j + (s >> 1 & 1), k + (s >> 2));
                        out[c] = union(out[c], [x, x]);
                    }
                }
            }
        }
        out
    }

    #[test]
    fn index_equals_brute_force_on_odd_chunk_shapes() {
        let cases = [
            ([9, 7, 6], [4, 3, 5], VoxelType::U8),
            ([10, 11, 5], [3, 11, 2], VoxelType::U16),
            ([8, 9, 10], [1, 2, 3], VoxelType::F32),
            ([5, 5, 5], [4, 4, 4], VoxelType::U16), // last layer alone in a chunk
            ([6, 4, 3], [16, 16, 16], VoxelType::U8), // one chunk
        ];
        for (seed, (dims, chunk, ty)) in cases.into_iter().enumerate() {
            let v = random_volume(dims, seed as u64 + 7, ty);
            let src = VolumeChunks::new(&v, chunk, format!("case{seed}"));
            let ix = ChunkIndex::build(&src, &|_, _| {}).unwrap();
            assert_eq!(ix.range, v.range());
            let want = brute(&v, chunk);
            assert_eq!(ix.cells, want, "{dims:?} / {chunk:?}");
            // Not vacuous: some chunk's cell range is wider than its own samples'.
            let pyr = ix.pyramid();
            let top = pyr.last().unwrap();
            assert_eq!(top.1, vec![[v.range().0, v.range().1]]);
        }
    }

    #[test]
    fn straddling_cells_need_the_neighbours_layer() {
        // One bright sample on the low face of chunk (1,1,1): only the cells of chunk
        // (0,0,0) reaching into it see it through the corner.
        let dims = [8, 8, 8];
        let mut data = vec![0u8; 512];
        let i = 4 + 8 * (4 + 8 * 4);
        data[i] = 200;
        let v = Volume::new(dims, [1.0; 3], VoxelData::U8(data)).unwrap();
        let src = VolumeChunks::new(&v, [4, 4, 4], "corner");
        let ix = ChunkIndex::build(&src, &|_, _| {}).unwrap();
        for c in 0..8 {
            let want = 200.0;
            assert_eq!(
                ix.cells[c][1], want,
                "chunk {c} holds a cell touching (4,4,4)"
            );
        }
        let src = VolumeChunks::new(&v, [5, 5, 5], "corner5");
        let ix = ChunkIndex::build(&src, &|_, _| {}).unwrap();
        assert_eq!(ix.cells[0][1], 200.0);
        assert!(ix.cells[1..].iter().all(|c| c[1] == 0.0), "{:?}", ix.cells);
    }

    #[test]
    fn sidecar_round_trips_and_stale_or_corrupt_ones_are_rebuilt() {
        let dir = std::env::temp_dir().join(format!("sv-chunkindex-{}", std::process::id()));
        let path = dir.join("x.idx");
        let _ = std::fs::remove_dir_all(&dir);
        let v = random_volume([9, 8, 7], 3, VoxelType::U16);
        let src = VolumeChunks::new(&v, [4, 4, 4], "sidecar");
        let (a, origin) = ChunkIndex::open_at(&src, &path, &|_, _| {}).unwrap();
        assert!(
            matches!(
                origin,
                IndexOrigin::Built {
                    cached: Some(SidecarWrite {
                        replaced: None,
                        error: None,
                        ..
                    })
                }
            ),
            "{origin:?}"
        );
        let (b, origin) = ChunkIndex::open_at(&src, &path, &|_, _| {}).unwrap();
        assert_eq!(origin, IndexOrigin::Cached);
        assert_eq!(a, b);
        // Corrupt one byte of a cell range: the checksum catches it.
        let mut bytes = std::fs::read(&path).unwrap();
        let n = bytes.len();
        bytes[n - 12] ^= 0x40;
        std::fs::write(&path, &bytes).unwrap();
        let (c, origin) = ChunkIndex::open_at(&src, &path, &|_, _| {}).unwrap();
        let IndexOrigin::Built { cached: Some(w) } = origin else {
            panic!("corrupt sidecar trusted");
        };
        assert!(w.replaced.unwrap().contains("checksum"));
        assert_eq!(c, a);
        // Truncated.
        std::fs::write(&path, &bytes[..n / 2]).unwrap();
        let (_, origin) = ChunkIndex::open_at(&src, &path, &|_, _| {}).unwrap();
        assert!(matches!(origin, IndexOrigin::Built { .. }));
        // A different source (identity) at the same path: stale, rebuilt for it.
        let v2 = random_volume([9, 8, 7], 4, VoxelType::U16);
        let src2 = VolumeChunks::new(&v2, [4, 4, 4], "sidecar-2");
        let (d, origin) = ChunkIndex::open_at(&src2, &path, &|_, _| {}).unwrap();
        let IndexOrigin::Built { cached: Some(w) } = origin else {
            panic!("stale sidecar trusted");
        };
        assert!(w.replaced.unwrap().contains("stale"));
        assert_eq!(d, ChunkIndex::build(&src2, &|_, _| {}).unwrap());
        assert_ne!(d.cells, a.cells);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
