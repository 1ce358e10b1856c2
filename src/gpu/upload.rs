//! Uploads: brick samples written into a bounded, reused host-visible staging buffer and
//! copied into the atlas with one `VkBufferImageCopy` region per brick at its atlas
//! offset (a brick larger than the staging buffer is split into z slabs, one region
//! each). When the pending bricks exceed the staging buffer, one call records one chunk;
//! the host submits it, waits, and calls again.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use ash::vk;
use gpu_allocator::MemoryLocation;

use super::barrier::{Barriers, ImageState, to_shader_read, to_transfer_dst};
use super::buffer::{Buffer, BufferDesc};
use super::context::Context;
use super::error::{Error, Result};
use super::image::{COLOR_LAYERS, Image};
use crate::core::Volume;

/// Default staging buffer size: 16 MiB.
pub const DEFAULT_STAGING_BYTES: u64 = 16 << 20;

/// One brick's samples and where they go.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BrickCopy {
    /// First sample of the brick in the volume.
    pub sample_lo: [u32; 3],
    /// Samples per axis.
    pub size: [u32; 3],
    /// Target atlas.
    pub atlas: u32,
    /// Texel offset in the atlas.
    pub offset: [u32; 3],
}

/// What one recorded chunk moves.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ChunkStats {
    /// Bytes copied from staging (bricks and colormap).
    pub bytes: u64,
    /// `VkBufferImageCopy` regions recorded.
    pub regions: u32,
    /// CPU milliseconds spent writing texels into staging.
    pub staging_write_ms: f64,
    /// True when more uploads are pending after this chunk.
    pub more: bool,
}

/// Staging buffer plus the queue of pending copies.
pub struct Uploader {
    staging: Buffer,
    pending: VecDeque<BrickCopy>,
    /// Slices of the front copy already recorded (a brick split into z slabs).
    front_done_z: u32,
    volume: Option<Arc<Volume>>,
    texel_bytes: u64,
    colormap: Option<Vec<u8>>,
}

fn align_up(x: u64, a: u64) -> u64 {
    x.div_ceil(a) * a
}

impl Uploader {
    /// A staging buffer of `staging_bytes` (at least 64 KiB).
    pub fn new(ctx: &Context, staging_bytes: u64) -> Result<Uploader> {
        let staging = Buffer::create(
            ctx,
            &BufferDesc {
                name: "upload staging",
                size: staging_bytes.max(64 << 10),
                usage: vk::BufferUsageFlags::TRANSFER_SRC,
                location: MemoryLocation::CpuToGpu,
            },
        )?;
        Ok(Uploader {
            staging,
            pending: VecDeque::new(),
            front_done_z: 0,
            volume: None,
            texel_bytes: 1,
            colormap: None,
        })
    }

    /// Staging capacity in bytes.
    pub fn capacity(&self) -> u64 {
        self.staging.size
    }

    /// Replaces the brick queue: `copies` of `volume`'s samples. Every copy's z-slice
    /// must fit the staging buffer.
    pub fn queue_bricks(&mut self, volume: Arc<Volume>, copies: Vec<BrickCopy>) -> Result<()> {
        let tb = volume.voxel_type().texel_size() as u64;
        for c in &copies {
            let slice = c.size[0] as u64 * c.size[1] as u64 * tb;
            if slice > self.capacity() {
                return Err(Error::invalid(
                    "staging buffer",
                    format!(
                        "{} bytes cannot hold one {}x{} slice of a brick ({slice} bytes)",
                        self.capacity(),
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

    /// Queues colormap texels (replacing any pending ones).
    pub fn queue_colormap(&mut self, texels: Vec<u8>) {
        self.colormap = Some(texels);
    }

    /// True when anything waits to be recorded.
    pub fn has_pending(&self) -> bool {
        !self.pending.is_empty() || self.colormap.is_some()
    }

    /// Bricks still queued (partially recorded ones included).
    pub fn pending_bricks(&self) -> usize {
        self.pending.len()
    }

    /// Records one chunk: pending colormap and bricks written to staging, barriers to
    /// transfer-dst, the copies, barriers to fragment-shader read. `states` is each
    /// atlas's current state and is updated; atlases still `Undefined` are transitioned
    /// even without a copy, so that every bound image is in a valid layout afterwards.
    ///
    /// # Safety
    /// `cb` records outside a render pass; the GPU has finished the previous chunk
    /// (the staging buffer is reused); images belong to `ctx`.
    pub unsafe fn record(
        &mut self,
        ctx: &Context,
        cb: vk::CommandBuffer,
        atlases: &[Image],
        atlas_states: &mut [ImageState],
        colormap: Option<(&Image, &mut ImageState)>,
    ) -> Result<ChunkStats> {
        let t0 = Instant::now();
        let cap = self.capacity();
        let tb = self.texel_bytes;
        let mut cursor = 0u64;
        let mut per_atlas: Vec<Vec<vk::BufferImageCopy>> = vec![Vec::new(); atlases.len()];
        let mut colormap_region = None;
        let mut stats = ChunkStats::default();
        let volume = self.volume.clone();
        let mapped = self.staging.mapped_mut()?;

        if let (Some(texels), Some((image, _))) = (&self.colormap, &colormap) {
            let n = texels.len() as u64;
            if n > cap {
                return Err(Error::invalid("colormap", "larger than the staging buffer"));
            }
            mapped[..texels.len()].copy_from_slice(texels);
            colormap_region = Some(
                vk::BufferImageCopy::default()
                    .buffer_offset(0)
                    .image_subresource(COLOR_LAYERS)
                    .image_extent(image.extent),
            );
            cursor = align_up(n, 16);
            stats.bytes += n;
            stats.regions += 1;
        }

        while let (Some(c), Some(vol)) = (self.pending.front().copied(), volume.as_deref()) {
            let slice_bytes = c.size[0] as u64 * c.size[1] as u64 * tb;
            let left_z = c.size[2] - self.front_done_z;
            let fit_z = ((cap - cursor.min(cap)) / slice_bytes).min(left_z as u64) as u32;
            if fit_z == 0 {
                break;
            }
            let atlas = atlases.get(c.atlas as usize).ok_or_else(|| {
                Error::invalid("atlas layout", format!("atlas {} does not exist", c.atlas))
            })?;
            let e = atlas.extent;
            if c.offset[0] + c.size[0] > e.width
                || c.offset[1] + c.size[1] > e.height
                || c.offset[2] + c.size[2] > e.depth
            {
                return Err(Error::invalid(
                    "atlas layout",
                    format!(
                        "brick at {:?} size {:?} exceeds atlas {} ({}x{}x{})",
                        c.offset, c.size, c.atlas, e.width, e.height, e.depth
                    ),
                ));
            }
            let z0 = self.front_done_z;
            let bytes = slice_bytes * fit_z as u64;
            let dst = &mut mapped[cursor as usize..(cursor + bytes) as usize];
            vol.write_texels(
                [
                    c.sample_lo[0] as usize,
                    c.sample_lo[1] as usize,
                    (c.sample_lo[2] + z0) as usize,
                ],
                [c.size[0] as usize, c.size[1] as usize, fit_z as usize],
                dst,
            );
            per_atlas[c.atlas as usize].push(
                vk::BufferImageCopy::default()
                    .buffer_offset(cursor)
                    .buffer_row_length(0)
                    .buffer_image_height(0)
                    .image_subresource(COLOR_LAYERS)
                    .image_offset(vk::Offset3D {
                        x: c.offset[0] as i32,
                        y: c.offset[1] as i32,
                        z: (c.offset[2] + z0) as i32,
                    })
                    .image_extent(vk::Extent3D {
                        width: c.size[0],
                        height: c.size[1],
                        depth: fit_z,
                    }),
            );
            stats.bytes += bytes;
            stats.regions += 1;
            cursor = align_up(cursor + bytes, 16);
            if fit_z == left_z {
                self.pending.pop_front();
                self.front_done_z = 0;
            } else {
                self.front_done_z += fit_z;
                break;
            }
        }
        stats.staging_write_ms = t0.elapsed().as_secs_f64() * 1e3;

        // Pre-barrier: every atlas that receives copies or is still undefined.
        let mut pre = Barriers::new();
        let mut post = Barriers::new();
        for (i, atlas) in atlases.iter().enumerate() {
            let state = atlas_states[i];
            if per_atlas[i].is_empty() && state != ImageState::Undefined {
                continue;
            }
            pre = pre.image(to_transfer_dst(atlas.raw, state));
            post = post.image(to_shader_read(atlas.raw, ImageState::TransferDst));
            atlas_states[i] = ImageState::FragmentShaderRead;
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
        }
        // SAFETY: the caller's contract: recording outside a render pass, GPU done with
        // the staging buffer; all regions lie inside staging and their images.
        unsafe {
            pre.record(&ctx.device, cb);
            if let Some((image, region)) = colormap_copy {
                ctx.device.cmd_copy_buffer_to_image(
                    cb,
                    self.staging.raw,
                    image,
                    vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                    &[region],
                );
            }
            for (i, regions) in per_atlas.iter().enumerate() {
                if !regions.is_empty() {
                    ctx.device.cmd_copy_buffer_to_image(
                        cb,
                        self.staging.raw,
                        atlases[i].raw,
                        vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                        regions,
                    );
                }
            }
            post.record(&ctx.device, cb);
        }
        stats.more = self.has_pending();
        if self.pending.is_empty() {
            // Nothing refers to the samples any more.
            self.volume = None;
        }
        Ok(stats)
    }

    /// Destroys the staging buffer. The GPU must be done with it.
    pub fn destroy(self, ctx: &Context) {
        self.staging.destroy(ctx);
    }
}
