//! The streaming uploader: a ring of staging chunks in persistently mapped host memory,
//! each tagged with the timeline value of the submission that copies out of it. One
//! [`StreamingUploader::record`] fills one free chunk — brick samples gathered straight
//! into the mapped memory, in parallel (rayon) unless told otherwise — and records its
//! copies; the host submits it and may call again at once: the CPU fills chunk k+1 while
//! the device copies chunk k. When no chunk is free (every tag still pending) nothing is
//! recorded and [`ChunkStats::ring_full`] says so.
//!
//! Chunks are allocated lazily, each sized to what its first fill needs (the pending
//! bytes rounded up to a power of two, at least [`MIN_CHUNK_BYTES`], at most
//! [`StreamDesc::chunk_bytes`]; a too small free chunk is replaced by a larger one), and
//! released by [`StreamingUploader::trim`] once nothing is pending and their copies
//! completed. So a 0.8 MB brick set costs one 1 MiB chunk while it streams and nothing
//! afterwards, while a large set still uses `chunk_count` chunks of `chunk_bytes`.
//! Only chunks whose timeline tag has passed are ever destroyed, so no deferred release
//! is needed.
//!
//! The uploader knows nothing about which bricks should be resident; the atlas residency
//! ([`super::atlas`]) queues copies and learns from [`ChunkStats::finished`] which
//! bricks a chunk completes.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use ash::vk;
use gpu_allocator::MemoryLocation;
use rayon::prelude::*;

use super::atlas::Atlas;
use super::barrier::{Barriers, ImageState, to_shader_read, to_transfer_dst};
use super::buffer::{Buffer, BufferDesc};
use super::context::Context;
use super::error::{Error, Result};
use super::image::{COLOR_LAYERS, Image};
use crate::core::Volume;

/// Default staging chunk size: 8 MiB.
pub const DEFAULT_CHUNK_BYTES: u64 = 8 << 20;
/// Default number of staging chunks in the ring.
pub const DEFAULT_CHUNK_COUNT: u32 = 3;
/// Smallest chunk we create.
pub const MIN_CHUNK_BYTES: u64 = 64 << 10;

/// The uploader's knobs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct StreamDesc {
    /// Largest bytes of one staging chunk (one submission's worth of copies; at least
    /// 64 KiB). Larger chunks mean fewer submissions; smaller ones a shorter first-copy
    /// latency and less staging memory. Chunks are allocated on demand and only as large
    /// as the pending uploads need, so this is a cap, not a reservation.
    pub chunk_bytes: u64,
    /// Chunks in the ring (≥ 1; the most that are allocated at once). With 1 the CPU waits for every copy; with 2 or more it
    /// gathers the next chunk while the device copies the previous one.
    pub chunk_count: u32,
    /// Gather texels with rayon (true) or on the calling thread.
    pub parallel_gather: bool,
}

impl Default for StreamDesc {
    fn default() -> Self {
        StreamDesc {
            chunk_bytes: DEFAULT_CHUNK_BYTES,
            chunk_count: DEFAULT_CHUNK_COUNT,
            parallel_gather: true,
        }
    }
}

/// One brick's samples and where they go.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BrickCopy {
    /// Index of the brick in the residency's brick list (reported back when done).
    pub brick: u32,
    /// First sample of the brick in the volume.
    pub sample_lo: [u32; 3],
    /// Texels per axis: the brick's samples plus `margin` ghost texels on each side.
    pub size: [u32; 3],
    /// Ghost texels on each side ([`crate::core::AtlasLayout::margin`]): the copy
    /// starts `margin` samples before `sample_lo`, clamped to the volume.
    pub margin: u32,
    /// Target atlas.
    pub atlas: u32,
    /// Texel offset in the atlas.
    pub offset: [u32; 3],
}

/// What one recorded chunk moves.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChunkStats {
    /// Bytes copied from staging (bricks and colormap).
    pub bytes: u64,
    /// `VkBufferImageCopy` regions recorded.
    pub regions: u32,
    /// CPU milliseconds spent gathering texels into staging.
    pub gather_ms: f64,
    /// Bricks whose last samples this chunk copies.
    pub finished: Vec<u32>,
    /// True when the colormap was copied in this chunk.
    pub colormap: bool,
    /// True when more uploads are pending after this chunk.
    pub more: bool,
    /// True when nothing could be recorded because every chunk is still in flight.
    pub ring_full: bool,
    /// Staging bytes allocated (all chunks) after this record.
    pub staging_bytes: u64,
}

struct Chunk {
    /// `None` until a fill needs it, and again after [`StreamingUploader::trim`].
    buffer: Option<Buffer>,
    /// Timeline value of the submission copying out of it (0: never used).
    tag: u64,
}

/// The staging ring plus the queue of pending copies.
pub struct StreamingUploader {
    chunks: Vec<Chunk>,
    desc: StreamDesc,
    pending: VecDeque<BrickCopy>,
    /// Slices of the front copy already recorded (a brick split into z slabs).
    front_done_z: u32,
    volume: Option<Arc<Volume>>,
    /// The further channels of a stack (interleaved with `volume`'s samples into
    /// multi-component texels); empty for one channel.
    more_channels: Vec<Arc<Volume>>,
    texel_bytes: u64,
    colormap: Option<Vec<u8>>,
}

fn align_up(x: u64, a: u64) -> u64 {
    x.div_ceil(a) * a
}

/// One piece of gather work: `nz` z-slices of a region, into `dst_offset` of staging.
struct GatherJob {
    /// First sample; may lie outside the volume by the ghost margin (clamped).
    lo: [i64; 3],
    size: [usize; 3],
    dst_offset: usize,
    bytes: usize,
}

/// Gather jobs are at most this many bytes, so one big brick still spreads over cores.
const GATHER_PIECE: u64 = 256 << 10;

impl StreamingUploader {
    /// Creates the ring of `chunk_count` empty slots (chunks are allocated when a fill
    /// needs them). Refuses a chunk count of 0 and a chunk size over the device's
    /// `maxMemoryAllocationSize` or `maxBufferSize`, so an impossible budget fails here
    /// rather than mid-upload.
    pub fn new(ctx: &Context, desc: StreamDesc) -> Result<StreamingUploader> {
        if desc.chunk_count == 0 {
            return Err(Error::invalid("staging ring", "chunk count 0"));
        }
        let size = desc.chunk_bytes.max(MIN_CHUNK_BYTES);
        let mut p11 = vk::PhysicalDeviceVulkan11Properties::default();
        let mut p13 = vk::PhysicalDeviceVulkan13Properties::default();
        let mut p2 = vk::PhysicalDeviceProperties2::default()
            .push_next(&mut p11)
            .push_next(&mut p13);
        // SAFETY: valid physical device of this instance; 1.3 is required.
        unsafe {
            ctx.instance()
                .get_physical_device_properties2(ctx.physical_device(), &mut p2)
        };
        let limit = p11.max_memory_allocation_size.min(p13.max_buffer_size);
        if size > limit {
            return Err(Error::invalid(
                "staging chunk",
                format!(
                    "{size} bytes exceed the device's largest allocation/buffer ({limit} bytes)"
                ),
            ));
        }
        let chunks = (0..desc.chunk_count)
            .map(|_| Chunk {
                buffer: None,
                tag: 0,
            })
            .collect();
        Ok(StreamingUploader {
            chunks,
            desc: StreamDesc {
                chunk_bytes: size,
                ..desc
            },
            pending: VecDeque::new(),
            front_done_z: 0,
            volume: None,
            more_channels: Vec::new(),
            texel_bytes: 1,
            colormap: None,
        })
    }

    /// The knobs in use (chunk size after clamping).
    pub fn desc(&self) -> StreamDesc {
        self.desc
    }

    /// Bytes of one chunk.
    pub fn chunk_bytes(&self) -> u64 {
        self.desc.chunk_bytes
    }

    /// Staging bytes allocated now (all chunks).
    pub fn staging_bytes(&self) -> u64 {
        self.chunks
            .iter()
            .filter_map(|c| c.buffer.as_ref())
            .map(|b| b.size)
            .sum()
    }

    /// Releases every chunk whose copies completed (tag ≤ `completed`) once nothing is
    /// pending: a finished set keeps no staging memory. Chunks still in flight are
    /// released by a later call.
    pub fn trim(&mut self, ctx: &Context, completed: u64) {
        if self.has_pending() {
            return;
        }
        for c in &mut self.chunks {
            if c.tag <= completed
                && let Some(b) = c.buffer.take()
            {
                b.destroy(ctx);
            }
        }
    }

    /// Checks that one z-slice of every brick of `volume` fits a chunk (before a brick
    /// set is accepted, so a refused set leaves everything as it was).
    /// `margin` is the atlas layout's ghost margin.
    pub fn check_fits(
        &self,
        volume: &Volume,
        bricks: &[crate::core::Brick],
        margin: u32,
    ) -> Result<()> {
        let tb = self.texel_size(volume);
        for b in bricks {
            let s = b.cells.sample_size().map(|n| n + 2 * margin);
            let slice = s[0] as u64 * s[1] as u64 * tb;
            if slice > self.chunk_bytes() {
                return Err(Error::invalid(
                    "staging chunk",
                    format!(
                        "{} bytes cannot hold one {}x{} slice of a brick ({slice} bytes); use larger chunks",
                        self.chunk_bytes(),
                        s[0],
                        s[1]
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Replaces the brick queue with `copies` of `volume`'s samples. Checked before
    /// anything changes: every copy's z-slice must fit one chunk.
    pub fn queue_bricks(&mut self, volume: Arc<Volume>, copies: Vec<BrickCopy>) -> Result<()> {
        let tb = self.texel_size(&volume);
        for c in &copies {
            let slice = c.size[0] as u64 * c.size[1] as u64 * tb;
            if slice > self.chunk_bytes() {
                return Err(Error::invalid(
                    "staging chunk",
                    format!(
                        "{} bytes cannot hold one {}x{} slice of a brick ({slice} bytes)",
                        self.chunk_bytes(),
                        c.size[0],
                        c.size[1]
                    ),
                ));
            }
        }
        self.texel_bytes = tb;
        self.volume = Some(volume);
        self.pending = copies.into();
        self.front_done_z = 0;
        Ok(())
    }

    /// Sets the further channels of a stack for the next [`Self::queue_bricks`] (empty:
    /// one channel); their texels interleave with the volume's.
    pub fn set_more_channels(&mut self, more: Vec<Arc<Volume>>) {
        self.more_channels = more;
    }

    /// Bytes per texel of `volume` with the current further channels.
    fn texel_size(&self, volume: &Volume) -> u64 {
        (volume.voxel_type().texel_size()
            * crate::core::channels::atlas_components(1 + self.more_channels.len())) as u64
    }

    /// Queues colormap texels (replacing any pending ones).
    pub fn queue_colormap(&mut self, texels: Vec<u8>) -> Result<()> {
        if texels.len() as u64 > self.chunk_bytes() {
            return Err(Error::invalid(
                "colormap",
                format!(
                    "{} bytes do not fit a {}-byte staging chunk",
                    texels.len(),
                    self.chunk_bytes()
                ),
            ));
        }
        self.colormap = Some(texels);
        Ok(())
    }

    /// True when anything waits to be recorded.
    pub fn has_pending(&self) -> bool {
        !self.pending.is_empty() || self.colormap.is_some()
    }

    /// Bricks still queued (partially recorded ones included).
    pub fn pending_bricks(&self) -> usize {
        self.pending.len()
    }

    /// The largest tag of any chunk (what to wait for before reading everything back).
    pub fn last_tag(&self) -> u64 {
        self.chunks.iter().map(|c| c.tag).max().unwrap_or(0)
    }

    /// The first chunk free at `completed` (the one the next `record` fills).
    pub fn free_chunk(&self, completed: u64) -> Option<usize> {
        self.chunks.iter().position(|c| c.tag <= completed)
    }

    /// Tag of chunk `i` (0 when never used).
    pub fn chunk_tag(&self, i: usize) -> u64 {
        self.chunks.get(i).map_or(0, |c| c.tag)
    }

    /// The smallest pending tag above `completed` (what to wait for when the ring is
    /// full), if any.
    pub fn oldest_in_flight(&self, completed: u64) -> Option<u64> {
        self.chunks
            .iter()
            .map(|c| c.tag)
            .filter(|&t| t > completed)
            .min()
    }

    /// Records one chunk: the pending colormap and as many brick slabs as fit, gathered
    /// into a free chunk, barriers to transfer-dst, the copies, barriers to
    /// fragment-shader read. Each atlas's state is updated; atlases
    /// still `Undefined` are transitioned even without a copy, so that every bound image
    /// is in a valid layout afterwards. Everything is checked before the queue changes,
    /// so an error leaves the queue as it was.
    ///
    /// # Safety
    /// `cb` records outside a render pass and is submitted in queue order after every
    /// earlier `record`'s command buffer, signalling the timeline value `tag`; `completed`
    /// is a value the timeline has reached; images belong to `ctx`.
    pub unsafe fn record(
        &mut self,
        ctx: &Context,
        cb: vk::CommandBuffer,
        completed: u64,
        tag: u64,
        atlases: &mut [Atlas],
        colormap: Option<(&Image, &mut ImageState)>,
    ) -> Result<ChunkStats> {
        let mut stats = ChunkStats::default();
        let needs_transition = atlases.iter().any(|a| a.state == ImageState::Undefined)
            || colormap
                .as_ref()
                .is_some_and(|(_, s)| **s == ImageState::Undefined);
        if !self.has_pending() && !needs_transition {
            return Ok(stats);
        }
        let Some(ci) = self.free_chunk(completed) else {
            stats.ring_full = true;
            stats.more = self.has_pending();
            stats.staging_bytes = self.staging_bytes();
            return Ok(stats);
        };
        let cap = self.chunk_bytes();
        let tb = self.texel_bytes;

        // Plan: buffer offsets and regions, without touching the queue.
        let mut per_atlas: Vec<Vec<vk::BufferImageCopy>> = vec![Vec::new(); atlases.len()];
        let mut jobs: Vec<GatherJob> = Vec::new();
        let mut cursor = 0u64;
        let mut colormap_region = None;
        if let (Some(texels), Some((image, _))) = (&self.colormap, &colormap) {
            colormap_region = Some(
                vk::BufferImageCopy::default()
                    .buffer_offset(0)
                    .image_subresource(COLOR_LAYERS)
                    .image_extent(image.extent),
            );
            cursor = align_up(texels.len() as u64, 16);
            stats.bytes += texels.len() as u64;
            stats.regions += 1;
        }
        let mut popped = 0usize;
        let mut done_z = self.front_done_z;
        if let Some(vol) = self.volume.as_deref() {
            for c in self.pending.iter() {
                let slice_bytes = c.size[0] as u64 * c.size[1] as u64 * tb;
                let left_z = c.size[2] - done_z;
                let fit_z = ((cap - cursor.min(cap)) / slice_bytes).min(left_z as u64) as u32;
                if fit_z == 0 {
                    break;
                }
                let e = atlases
                    .get(c.atlas as usize)
                    .ok_or_else(|| {
                        Error::invalid("atlas layout", format!("atlas {} does not exist", c.atlas))
                    })?
                    .image
                    .extent;
                let dims = vol.dims();
                if c.offset[0] + c.size[0] > e.width
                    || c.offset[1] + c.size[1] > e.height
                    || c.offset[2] + c.size[2] > e.depth
                    || (0..3).any(|a| {
                        (c.sample_lo[a] + c.size[a]) as usize > dims[a] + 2 * c.margin as usize
                    })
                {
                    return Err(Error::invalid(
                        "atlas layout",
                        format!(
                            "brick {} at {:?} size {:?} exceeds atlas {} ({}x{}x{}) or the volume",
                            c.brick, c.offset, c.size, c.atlas, e.width, e.height, e.depth
                        ),
                    ));
                }
                let bytes = slice_bytes * fit_z as u64;
                per_atlas[c.atlas as usize].push(
                    vk::BufferImageCopy::default()
                        .buffer_offset(cursor)
                        .image_subresource(COLOR_LAYERS)
                        .image_offset(vk::Offset3D {
                            x: c.offset[0] as i32,
                            y: c.offset[1] as i32,
                            z: (c.offset[2] + done_z) as i32,
                        })
                        .image_extent(vk::Extent3D {
                            width: c.size[0],
                            height: c.size[1],
                            depth: fit_z,
                        }),
                );
                // Gather pieces of at most GATHER_PIECE bytes (whole z-slices).
                let per_piece = (GATHER_PIECE / slice_bytes).max(1) as u32;
                let mut z = 0;
                while z < fit_z {
                    let nz = per_piece.min(fit_z - z);
                    jobs.push(GatherJob {
                        lo: [
                            c.sample_lo[0] as i64 - c.margin as i64,
                            c.sample_lo[1] as i64 - c.margin as i64,
                            (c.sample_lo[2] + done_z + z) as i64 - c.margin as i64,
                        ],
                        size: [c.size[0] as usize, c.size[1] as usize, nz as usize],
                        dst_offset: (cursor + z as u64 * slice_bytes) as usize,
                        bytes: (nz as u64 * slice_bytes) as usize,
                    });
                    z += nz;
                }
                stats.bytes += bytes;
                stats.regions += 1;
                cursor = align_up(cursor + bytes, 16);
                if fit_z == left_z {
                    stats.finished.push(c.brick);
                    popped += 1;
                    done_z = 0;
                } else {
                    done_z += fit_z;
                    break;
                }
            }
        }

        // The chunk, allocated (or replaced by a larger one) to hold `cursor` bytes. A
        // free chunk's copies completed, so replacing it at once is safe. A failed
        // allocation leaves the queue as it was.
        let need = cursor.min(cap);
        let chunk = &mut self.chunks[ci];
        if need > 0 && chunk.buffer.as_ref().is_none_or(|b| b.size < need) {
            if let Some(old) = chunk.buffer.take() {
                old.destroy(ctx);
            }
            let size = need.next_power_of_two().clamp(MIN_CHUNK_BYTES, cap);
            chunk.buffer = Some(Buffer::create(
                ctx,
                &BufferDesc {
                    name: &format!("upload staging {ci}"),
                    size,
                    usage: vk::BufferUsageFlags::TRANSFER_SRC,
                    location: MemoryLocation::CpuToGpu,
                },
            )?);
        }

        // Gather straight into the mapped chunk.
        let t0 = Instant::now();
        let parallel = self.desc.parallel_gather;
        let volume = self.volume.clone();
        let more = self.more_channels.clone();
        let chunk = &mut self.chunks[ci];
        let mut staging = vk::Buffer::null();
        if let Some(buffer) = chunk.buffer.as_mut().filter(|_| need > 0) {
            staging = buffer.raw;
            let mapped = buffer.mapped_mut()?;
            if let (Some(texels), true) = (&self.colormap, colormap_region.is_some()) {
                mapped[..texels.len()].copy_from_slice(texels);
            }
            gather_into(mapped, volume.as_deref(), &more, &jobs, parallel);
        }
        stats.gather_ms = t0.elapsed().as_secs_f64() * 1e3;
        chunk.tag = tag;
        stats.staging_bytes = self.staging_bytes();

        // Commit the queue only now that nothing can fail any more.
        self.pending.drain(..popped);
        self.front_done_z = done_z;

        let mut pre = Barriers::new();
        let mut post = Barriers::new();
        for (i, atlas) in atlases.iter_mut().enumerate() {
            if per_atlas[i].is_empty() && atlas.state != ImageState::Undefined {
                continue;
            }
            pre = pre.image(to_transfer_dst(atlas.image.raw, atlas.state));
            post = post.image(to_shader_read(atlas.image.raw, ImageState::TransferDst));
            atlas.state = ImageState::FragmentShaderRead;
        }
        let mut colormap_copy = None;
        if let Some((image, state)) = colormap
            && (colormap_region.is_some() || *state == ImageState::Undefined)
        {
            pre = pre.image(to_transfer_dst(image.raw, *state));
            post = post.image(to_shader_read(image.raw, ImageState::TransferDst));
            *state = ImageState::FragmentShaderRead;
            colormap_copy = colormap_region.map(|r| (image.raw, r));
        }
        if colormap_copy.is_some() {
            self.colormap = None;
            stats.colormap = true;
        }
        // SAFETY: the caller's contract: recording outside a render pass; the chunk's
        // previous copies completed (its tag ≤ `completed`); every region lies inside the
        // chunk and its image (checked above).
        unsafe {
            pre.record(ctx.device(), cb);
            if let Some((image, region)) = colormap_copy {
                ctx.device().cmd_copy_buffer_to_image(
                    cb,
                    staging,
                    image,
                    vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                    &[region],
                );
            }
            for (i, regions) in per_atlas.iter().enumerate() {
                if !regions.is_empty() {
                    ctx.device().cmd_copy_buffer_to_image(
                        cb,
                        staging,
                        atlases[i].image.raw,
                        vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                        regions,
                    );
                }
            }
            post.record(ctx.device(), cb);
        }
        stats.more = self.has_pending();
        if self.pending.is_empty() {
            // Nothing refers to the samples any more.
            self.volume = None;
        }
        Ok(stats)
    }

    /// Destroys the chunks. The GPU must be done with them.
    pub fn destroy(self, ctx: &Context) {
        for b in self.chunks.into_iter().filter_map(|c| c.buffer) {
            b.destroy(ctx);
        }
    }
}

/// Gathers each job's samples of `volume` into its part of `mapped`.
fn gather_into(
    mapped: &mut [u8],
    volume: Option<&Volume>,
    more: &[Arc<Volume>],
    jobs: &[GatherJob],
    parallel: bool,
) {
    let Some(vol) = volume else {
        return;
    };
    let mut parts: Vec<(&GatherJob, &mut [u8])> = Vec::with_capacity(jobs.len());
    let mut rest: &mut [u8] = mapped;
    let mut pos = 0usize;
    for j in jobs {
        let (_, tail) = std::mem::take(&mut rest).split_at_mut(j.dst_offset - pos);
        let (part, tail) = tail.split_at_mut(j.bytes);
        parts.push((j, part));
        rest = tail;
        pos = j.dst_offset + j.bytes;
    }
    let mut all: Vec<&Volume> = vec![vol];
    all.extend(more.iter().map(|v| v.as_ref()));
    let gather = |(j, dst): (&GatherJob, &mut [u8])| {
        crate::core::channels::write_texels(&all, j.lo, j.size, dst)
    };
    if parallel {
        parts.into_par_iter().for_each(gather);
    } else {
        parts.into_iter().for_each(gather);
    }
}
