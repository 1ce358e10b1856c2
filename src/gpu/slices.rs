//! Slice drawing: the pipeline and its samplers, the descriptor sets binding each atlas
//! with the colormap, a per-frame-slot vertex ring, push constants, and the draws.
//!
//! Descriptor sets are never updated while a submission may use them: a change of
//! atlases or colormap image allocates a new pool and parks the old one in the
//! [`DeferredRelease`]. A frame slot's vertex buffer is rewritten only after the
//! timeline passed the submission that last drew from it.

use ash::vk;
use gpu_allocator::MemoryLocation;

use super::atlas::Atlas;
use super::buffer::{Buffer, BufferDesc};
use super::context::Context;
use super::error::{Error, Result, VkResultExt};
use super::image::Image;
use super::pipeline::{PipelineKind, RenderTarget, SlicePipeline, SlicePushConstants};
use super::release::{DeferredRelease, Garbage};
use super::timeline::Timeline;
use crate::core::{DrawRange, Interpolation, SliceGeometry};

/// What one frame in flight owns.
#[derive(Default)]
struct FrameSlot {
    vertices: Option<Buffer>,
    vertex_count: u64,
    draws: Vec<DrawRange>,
    spacing: f32,
    /// Timeline value of the last submission drawing from `vertices`.
    tag: u64,
}

/// Pipeline, samplers, descriptor sets and the vertex ring.
pub struct SliceDraw {
    pipeline: SlicePipeline,
    /// What `pipeline` draws into (for the stack pipeline made on demand).
    target: RenderTarget,
    /// The composite pipeline for stacks ([`PipelineKind::Channels`]), made by
    /// [`SliceDraw::enable_channels`]; same set and push-constant layout.
    channels_pipeline: Option<SlicePipeline>,
    /// Draw with `channels_pipeline`.
    channels: bool,
    atlas_sampler: vk::Sampler,
    linear_sampler: vk::Sampler,
    nearest_sampler: vk::Sampler,
    pool: vk::DescriptorPool,
    sets: Vec<vk::DescriptorSet>,
    slots: Vec<FrameSlot>,
    slot: usize,
}

impl SliceDraw {
    /// Pipeline `kind` for `target`, samplers, `frames_in_flight` empty slots. A
    /// failure destroys what was made.
    pub fn new(
        ctx: &Context,
        target: &RenderTarget,
        frames_in_flight: u32,
        kind: PipelineKind,
    ) -> Result<SliceDraw> {
        let pipeline = SlicePipeline::create_kind(ctx, target, kind)?;
        let mut d = SliceDraw {
            pipeline,
            target: *target,
            channels_pipeline: None,
            channels: false,
            atlas_sampler: vk::Sampler::null(),
            linear_sampler: vk::Sampler::null(),
            nearest_sampler: vk::Sampler::null(),
            pool: vk::DescriptorPool::null(),
            sets: Vec::new(),
            slots: (0..frames_in_flight.max(1))
                .map(|_| FrameSlot::default())
                .collect(),
            slot: 0,
        };
        match d.create_samplers(ctx) {
            Ok(()) => Ok(d),
            Err(e) => {
                d.destroy(ctx);
                Err(e)
            }
        }
    }

    fn create_samplers(&mut self, ctx: &Context) -> Result<()> {
        let sampler = |filter: vk::Filter, name: &str| -> Result<vk::Sampler> {
            let mode = vk::SamplerAddressMode::CLAMP_TO_EDGE;
            let info = vk::SamplerCreateInfo::default()
                .mag_filter(filter)
                .min_filter(filter)
                .mipmap_mode(vk::SamplerMipmapMode::NEAREST)
                .address_mode_u(mode)
                .address_mode_v(mode)
                .address_mode_w(mode)
                .max_lod(0.0);
            // SAFETY: valid device and create info.
            let s = unsafe { ctx.device().create_sampler(&info, None) }.vk("vkCreateSampler")?;
            ctx.name(s, name);
            Ok(s)
        };
        self.atlas_sampler = sampler(vk::Filter::LINEAR, "atlas sampler")?;
        self.linear_sampler = sampler(vk::Filter::LINEAR, "colormap sampler (linear)")?;
        self.nearest_sampler = sampler(vk::Filter::NEAREST, "colormap sampler (nearest)")?;
        Ok(())
    }

    /// Makes the stack pipeline (once).
    pub fn enable_channels(&mut self, ctx: &Context) -> Result<()> {
        if self.channels_pipeline.is_none() {
            self.channels_pipeline = Some(SlicePipeline::create_kind(
                ctx,
                &self.target,
                PipelineKind::Channels,
            )?);
        }
        Ok(())
    }

    /// Draws stacks (true; [`SliceDraw::enable_channels`] first) or one channel.
    pub fn use_channels(&mut self, on: bool) {
        self.channels = on && self.channels_pipeline.is_some();
    }

    /// The colormap sampler for `interpolation`.
    pub fn colormap_sampler(&self, interpolation: Interpolation) -> vk::Sampler {
        match interpolation {
            Interpolation::Linear => self.linear_sampler,
            Interpolation::Nearest => self.nearest_sampler,
        }
    }

    /// Frame slots (frames in flight).
    pub fn slot_count(&self) -> usize {
        self.slots.len()
    }

    /// The current slot.
    pub fn slot(&self) -> usize {
        self.slot
    }

    /// Vertices of the current slot's geometry.
    pub fn vertex_count(&self) -> u64 {
        self.slots[self.slot].vertex_count
    }

    /// Vertex buffer bytes of all slots.
    pub fn vertex_bytes(&self) -> u64 {
        self.slots
            .iter()
            .filter_map(|s| s.vertices.as_ref())
            .map(|b| b.size)
            .sum()
    }

    /// New descriptor sets: one per atlas, each with the colormap. The new pool is made
    /// first (a failure keeps the old sets); the old pool is parked until `after`.
    pub fn rebind(
        &mut self,
        ctx: &Context,
        release: &mut DeferredRelease,
        after: u64,
        atlases: &[Atlas],
        colormap: &Image,
        interpolation: Interpolation,
    ) -> Result<()> {
        let n = atlases.len() as u32;
        let (pool, sets) = if n == 0 {
            (vk::DescriptorPool::null(), Vec::new())
        } else {
            let sizes = [vk::DescriptorPoolSize::default()
                .ty(vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
                .descriptor_count(2 * n)];
            let info = vk::DescriptorPoolCreateInfo::default()
                .max_sets(n)
                .pool_sizes(&sizes);
            // SAFETY: valid device and create info.
            let pool = unsafe { ctx.device().create_descriptor_pool(&info, None) }
                .vk("vkCreateDescriptorPool")?;
            ctx.name(pool, "slice descriptors");
            let layouts = vec![self.pipeline.set_layout; n as usize];
            let info = vk::DescriptorSetAllocateInfo::default()
                .descriptor_pool(pool)
                .set_layouts(&layouts);
            // SAFETY: the pool has room for exactly these sets.
            let sets = match unsafe { ctx.device().allocate_descriptor_sets(&info) } {
                Ok(s) => s,
                Err(r) => {
                    // SAFETY: just made, unused.
                    unsafe { ctx.device().destroy_descriptor_pool(pool, None) };
                    return Err(Error::from_vk("vkAllocateDescriptorSets", r));
                }
            };
            (pool, sets)
        };
        let cm_sampler = match interpolation {
            Interpolation::Linear => self.linear_sampler,
            Interpolation::Nearest => self.nearest_sampler,
        };
        for (i, (set, atlas)) in sets.iter().zip(atlases).enumerate() {
            ctx.name(*set, &format!("atlas {i} descriptors"));
            let atlas_info = [vk::DescriptorImageInfo::default()
                .sampler(self.atlas_sampler)
                .image_view(atlas.image.view)
                .image_layout(vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL)];
            let cm_info = [vk::DescriptorImageInfo::default()
                .sampler(cm_sampler)
                .image_view(colormap.view)
                .image_layout(vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL)];
            let writes = [
                vk::WriteDescriptorSet::default()
                    .dst_set(*set)
                    .dst_binding(0)
                    .descriptor_type(vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
                    .image_info(&atlas_info),
                vk::WriteDescriptorSet::default()
                    .dst_set(*set)
                    .dst_binding(1)
                    .descriptor_type(vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
                    .image_info(&cm_info),
            ];
            // SAFETY: fresh sets no submission uses; views and samplers are alive.
            unsafe { ctx.device().update_descriptor_sets(&writes, &[]) };
        }
        let old = std::mem::replace(&mut self.pool, pool);
        if old != vk::DescriptorPool::null() {
            release.push(after, Garbage::DescriptorPool(old));
        }
        self.sets = sets;
        Ok(())
    }

    /// True when descriptor sets exist for `n` atlases.
    pub fn bound(&self, n: usize) -> bool {
        self.sets.len() == n && n > 0
    }

    /// Moves to the next slot (waiting until the timeline passed its last draw) and
    /// writes `geometry` into its vertex buffer. `n_atlases` bounds the draw ranges.
    pub fn set_geometry(
        &mut self,
        ctx: &Context,
        timeline: &Timeline,
        geometry: &SliceGeometry,
        n_atlases: u32,
    ) -> Result<()> {
        let n_vertices = geometry.vertices.len() as u64;
        for d in &geometry.draws {
            if d.atlas >= n_atlases || d.first_vertex as u64 + d.vertex_count as u64 > n_vertices {
                return Err(Error::invalid(
                    "slice geometry",
                    format!("draw {d:?} outside {n_vertices} vertices / {n_atlases} atlases"),
                ));
            }
        }
        if !(geometry.spacing.is_finite() && geometry.spacing > 0.0) {
            return Err(Error::invalid(
                "slice geometry",
                format!("slice spacing {}", geometry.spacing),
            ));
        }
        let next = (self.slot + 1) % self.slots.len();
        timeline.wait(ctx, self.slots[next].tag)?;
        self.slot = next;
        let slot = &mut self.slots[next];
        let bytes: &[u8] = bytemuck::cast_slice(&geometry.vertices);
        if !bytes.is_empty() {
            let have = slot.vertices.as_ref().map_or(0, |b| b.size);
            if have < bytes.len() as u64 {
                let size = (bytes.len() as u64).next_power_of_two();
                let buffer = Buffer::create(
                    ctx,
                    &BufferDesc {
                        name: &format!("slice vertices {next}"),
                        size,
                        usage: vk::BufferUsageFlags::VERTEX_BUFFER,
                        location: MemoryLocation::CpuToGpu,
                    },
                )?;
                // The slot's last draw completed (waited above): destroy at once.
                if let Some(old) = slot.vertices.replace(buffer) {
                    old.destroy(ctx);
                }
            }
            if let Some(vb) = slot.vertices.as_mut() {
                // Host-coherent memory; the host's vkQueueSubmit makes the write visible.
                vb.mapped_mut()?[..bytes.len()].copy_from_slice(bytes);
            }
        }
        slot.vertex_count = n_vertices;
        slot.draws = geometry.draws.clone();
        slot.spacing = geometry.spacing;
        Ok(())
    }

    /// Slice spacing of the current slot's geometry (0 before any).
    pub fn spacing(&self) -> f32 {
        self.slots[self.slot].spacing
    }

    /// Records the current slot's draws and tags the slot with `tag`.
    ///
    /// # Safety
    /// `cb` is recording inside a render pass or dynamic rendering compatible with the
    /// pipeline's target; every atlas and the colormap bound by the sets are in
    /// `SHADER_READ_ONLY_OPTIMAL` when `cb` executes; `cb` is submitted signalling `tag`.
    pub unsafe fn record(
        &mut self,
        ctx: &Context,
        cb: vk::CommandBuffer,
        area: vk::Rect2D,
        push: &SlicePushConstants,
        tag: u64,
    ) {
        let a = area;
        let slot = &mut self.slots[self.slot];
        slot.tag = slot.tag.max(tag);
        let d = &ctx.device();
        // SAFETY: the caller's contract; every handle is ours and alive, draw ranges were
        // checked against the vertex count in `set_geometry` and against the atlas count
        // (sets) below.
        unsafe {
            d.cmd_set_viewport(
                cb,
                0,
                &[vk::Viewport {
                    x: a.offset.x as f32,
                    y: a.offset.y as f32,
                    width: a.extent.width as f32,
                    height: a.extent.height as f32,
                    min_depth: 0.0,
                    max_depth: 1.0,
                }],
            );
            d.cmd_set_scissor(cb, 0, &[a]);
            let (Some(vb), false) = (&slot.vertices, slot.draws.is_empty()) else {
                return;
            };
            let pipeline = match (&self.channels_pipeline, self.channels) {
                (Some(p), true) => p,
                _ => &self.pipeline,
            };
            let raw = pipeline.for_shading(push.shade.is_on());
            d.cmd_bind_pipeline(cb, vk::PipelineBindPoint::GRAPHICS, raw);
            d.cmd_push_constants(
                cb,
                pipeline.layout,
                vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT,
                0,
                bytemuck::bytes_of(push),
            );
            d.cmd_bind_vertex_buffers(cb, 0, &[vb.raw], &[0]);
            let mut bound = None;
            for r in &slot.draws {
                let Some(&set) = self.sets.get(r.atlas as usize) else {
                    continue;
                };
                if r.vertex_count == 0 {
                    continue;
                }
                if bound != Some(r.atlas) {
                    d.cmd_bind_descriptor_sets(
                        cb,
                        vk::PipelineBindPoint::GRAPHICS,
                        pipeline.layout,
                        0,
                        &[set],
                        &[],
                    );
                    bound = Some(r.atlas);
                }
                d.cmd_draw(cb, r.vertex_count, 1, r.first_vertex, 0);
            }
        }
    }

    /// Drops the current geometry (after a brick-set change its texture coordinates may
    /// point at reused atlas space).
    pub fn clear_geometry(&mut self) {
        for s in &mut self.slots {
            s.draws.clear();
        }
    }

    /// Destroys buffers, pool, samplers and pipeline. The GPU must be done with them.
    pub fn destroy(self, ctx: &Context) {
        for v in self.slots.into_iter().filter_map(|s| s.vertices) {
            v.destroy(ctx);
        }
        // SAFETY: all ours; null handles (never created) are no-ops.
        unsafe {
            ctx.device().destroy_descriptor_pool(self.pool, None);
            ctx.device().destroy_sampler(self.nearest_sampler, None);
            ctx.device().destroy_sampler(self.linear_sampler, None);
            ctx.device().destroy_sampler(self.atlas_sampler, None);
        }
        if let Some(p) = self.channels_pipeline {
            p.destroy(ctx);
        }
        self.pipeline.destroy(ctx);
    }
}
