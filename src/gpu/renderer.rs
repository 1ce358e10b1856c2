//! The embeddable renderer. It owns the atlas images, the colormap, the slice pipeline,
//! the staging and vertex buffers and a timestamp query pool; it never owns the host's
//! command buffers, render targets or queue, and never submits or waits.
//!
//! Per frame the host calls, in order:
//! 1. [`Renderer::record_uploads`] outside a render pass (uploads what is pending, one
//!    staging-sized chunk per call, and resets this frame's timestamps);
//! 2. [`Renderer::record_draw`] inside its pass (dynamic rendering or the render pass
//!    given in [`RendererDesc::target`]); the colour attachment must be in
//!    `COLOR_ATTACHMENT_OPTIMAL` and is blended onto (premultiplied, back to front).
//!
//! Before both, [`Renderer::set_geometry`] gives the frame's slice polygons; it moves to
//! the next of [`RendererDesc::frames_in_flight`] vertex buffers, so the host only has
//! to have finished the frame that used that buffer last.
//!
//! After `record_uploads` the atlases and the colormap are in
//! `SHADER_READ_ONLY_OPTIMAL`. Calls that change the volume, bricks or colormap
//! (`set_volume`, `set_colormap`) must come when the GPU has finished every frame that
//! used the previous data (we keep one copy of those, not one per frame in flight),
//! and a chunk of uploads needs the previous chunk finished (one staging buffer).

use std::collections::HashSet;
use std::sync::Arc;

use ash::vk;
use gpu_allocator::MemoryLocation;

use super::barrier::ImageState;
use super::buffer::{Buffer, BufferDesc};
use super::context::Context;
use super::error::{Error, Result, VkResultExt};
use super::image::{Image, ImageDesc};
use super::pipeline::{RenderTarget, SlicePipeline, SlicePushConstants};
use super::upload::{BrickCopy, ChunkStats, DEFAULT_STAGING_BYTES, Uploader};
use crate::core::transfer::correct_alpha;
use crate::core::{
    AtlasLayout, Brick, CellBox, DrawRange, Interpolation, SliceGeometry, TransferFunction, Volume,
    VoxelType,
};

/// How to build a [`Renderer`].
#[derive(Clone, Copy, Debug)]
pub struct RendererDesc {
    /// What the pipeline draws into.
    pub target: RenderTarget,
    /// Staging buffer bytes (bounded; uploads larger than this go in chunks).
    pub staging_bytes: u64,
    /// Frames the host keeps in flight (≥ 1). Each has its own vertex buffer and
    /// timestamps; [`Renderer::set_geometry`] moves to the next one, so it may be
    /// called once the frame `frames_in_flight` frames back has finished.
    pub frames_in_flight: u32,
}

impl RendererDesc {
    /// Dynamic rendering into `color_format`, one sample, default staging size.
    pub fn dynamic(color_format: vk::Format) -> Self {
        RendererDesc {
            target: RenderTarget::Dynamic {
                color_format,
                samples: vk::SampleCountFlags::TYPE_1,
            },
            staging_bytes: DEFAULT_STAGING_BYTES,
            frames_in_flight: 1,
        }
    }
}

/// The view of one draw.
#[derive(Clone, Copy, Debug)]
pub struct DrawView {
    /// World → Vulkan clip space ([`crate::core::Camera::view_projection`]).
    pub view_proj: glam::Mat4,
    /// Viewport and scissor rectangle in the render target.
    pub area: vk::Rect2D,
}

/// GPU times from the last frame's timestamps, in milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GpuTimings {
    /// The copies of the last `record_uploads` (None when it copied nothing or the
    /// queue has no timestamps).
    pub upload_ms: Option<f64>,
    /// The draws of the last `record_draw`.
    pub draw_ms: Option<f64>,
}

/// What a [`Renderer::set_volume`] call queued.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LayoutChange {
    /// Bricks queued for upload.
    pub bricks_queued: usize,
    /// Bricks that kept their place and are not uploaded again.
    pub bricks_kept: usize,
    /// True when the atlas images were (re)created.
    pub atlases_recreated: bool,
}

const QUERY_UPLOAD_BEGIN: u32 = 0;
const QUERY_UPLOAD_END: u32 = 1;
const QUERY_DRAW_BEGIN: u32 = 2;
const QUERY_DRAW_END: u32 = 3;
const QUERY_COUNT: u32 = 4;

struct Colormap {
    image: Image,
    state: ImageState,
    table: Vec<[f32; 4]>,
    domain: (f32, f32),
    interpolation: Interpolation,
    unit_distance: f32,
    /// The slice spacing the uploaded opacities are corrected for.
    corrected_for: f32,
}

/// What one frame in flight owns.
#[derive(Default)]
struct FrameSlot {
    vertices: Option<Buffer>,
    vertex_count: u64,
    draws: Vec<DrawRange>,
    upload_stamped: bool,
    draw_stamped: bool,
}

/// Atlas, colormap, pipeline and per-frame geometry of one volume.
pub struct Renderer {
    pipeline: SlicePipeline,
    atlas_sampler: vk::Sampler,
    linear_sampler: vk::Sampler,
    nearest_sampler: vk::Sampler,
    descriptor_pool: vk::DescriptorPool,
    sets: Vec<vk::DescriptorSet>,
    atlases: Vec<Image>,
    atlas_states: Vec<ImageState>,
    atlas_format: vk::Format,
    colormap_format: vk::Format,
    colormap: Option<Colormap>,
    /// Bricks as placed now: (cells, atlas, offset).
    placed: HashSet<(CellBox, [u32; 4])>,
    volume: Option<Arc<Volume>>,
    uploader: Uploader,
    slots: Vec<FrameSlot>,
    slot: usize,
    slice_spacing: Option<f32>,
    /// `QUERY_COUNT` timestamps per slot.
    query_pool: vk::QueryPool,
}

impl Renderer {
    /// Creates pipeline, samplers, staging buffer and query pool.
    pub fn new(ctx: &Context, desc: &RendererDesc) -> Result<Renderer> {
        let pipeline = SlicePipeline::create(ctx, &desc.target)?;
        let mut r = Renderer {
            pipeline,
            atlas_sampler: vk::Sampler::null(),
            linear_sampler: vk::Sampler::null(),
            nearest_sampler: vk::Sampler::null(),
            descriptor_pool: vk::DescriptorPool::null(),
            sets: Vec::new(),
            atlases: Vec::new(),
            atlas_states: Vec::new(),
            atlas_format: vk::Format::UNDEFINED,
            colormap_format: vk::Format::UNDEFINED,
            colormap: None,
            placed: HashSet::new(),
            volume: None,
            uploader: match Uploader::new(ctx, desc.staging_bytes) {
                Ok(u) => u,
                Err(e) => {
                    // Only the pipeline exists so far.
                    return Err(e);
                }
            },
            slots: (0..desc.frames_in_flight.max(1))
                .map(|_| FrameSlot::default())
                .collect(),
            slot: 0,
            slice_spacing: None,
            query_pool: vk::QueryPool::null(),
        };
        match r.create_rest(ctx) {
            Ok(()) => Ok(r),
            Err(e) => {
                r.destroy(ctx);
                Err(e)
            }
        }
    }

    fn create_rest(&mut self, ctx: &Context) -> Result<()> {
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
            let s = unsafe { ctx.device.create_sampler(&info, None) }.vk("vkCreateSampler")?;
            ctx.name(s, name);
            Ok(s)
        };
        self.atlas_sampler = sampler(vk::Filter::LINEAR, "atlas sampler")?;
        self.linear_sampler = sampler(vk::Filter::LINEAR, "colormap sampler (linear)")?;
        self.nearest_sampler = sampler(vk::Filter::NEAREST, "colormap sampler (nearest)")?;
        self.colormap_format = pick_colormap_format(ctx)?;
        if ctx.timestamp_period().is_some() {
            let info = vk::QueryPoolCreateInfo::default()
                .query_type(vk::QueryType::TIMESTAMP)
                .query_count(QUERY_COUNT * self.slots.len() as u32);
            // SAFETY: valid device and create info.
            self.query_pool =
                unsafe { ctx.device.create_query_pool(&info, None) }.vk("vkCreateQueryPool")?;
            ctx.name(self.query_pool, "sparsevol timestamps");
        }
        Ok(())
    }

    /// Sets the volume and its bricks as placed by `layout`. When the atlas extents and
    /// format stay the same, bricks that keep their cells and place are not uploaded
    /// again; otherwise the atlases are recreated and every brick is queued.
    pub fn set_volume(
        &mut self,
        ctx: &Context,
        volume: Arc<Volume>,
        bricks: &[Brick],
        layout: &AtlasLayout,
    ) -> Result<LayoutChange> {
        let texel = volume.voxel_type().texel_size() as u32;
        if layout.texel_bytes != texel {
            return Err(Error::invalid(
                "atlas layout",
                format!(
                    "{} bytes per texel, but {} volumes need {texel}",
                    layout.texel_bytes,
                    volume.voxel_type()
                ),
            ));
        }
        if layout.placements.len() != bricks.len() {
            return Err(Error::invalid(
                "atlas layout",
                format!(
                    "{} placements for {} bricks",
                    layout.placements.len(),
                    bricks.len()
                ),
            ));
        }
        let max3d = ctx.properties.limits.max_image_dimension3_d;
        let dims = volume.dims();
        for (i, (b, p)) in bricks.iter().zip(&layout.placements).enumerate() {
            let e = layout.atlases.get(p.atlas as usize).ok_or_else(|| {
                Error::invalid("atlas layout", format!("brick {i}: no atlas {}", p.atlas))
            })?;
            let s = b.cells.sample_size();
            if (0..3).any(|a| p.offset[a] + s[a] > e[a])
                || (0..3).any(|a| b.cells.hi[a] as usize >= dims[a] || b.cells.is_empty())
            {
                return Err(Error::invalid(
                    "atlas layout",
                    format!(
                        "brick {i} ({:?}) does not fit its atlas or the volume",
                        b.cells
                    ),
                ));
            }
        }
        if let Some(e) = layout.atlases.iter().find(|e| e.iter().any(|&n| n > max3d)) {
            return Err(Error::Unsupported(format!(
                "atlas {e:?} exceeds maxImageDimension3D {max3d}"
            )));
        }
        let format = match volume.voxel_type() {
            VoxelType::U8 => vk::Format::R8_UNORM,
            VoxelType::U16 | VoxelType::F32 => vk::Format::R16_UNORM,
        };
        let same_volume = self
            .volume
            .as_ref()
            .is_some_and(|v| Arc::ptr_eq(v, &volume));
        let same_atlases = same_volume
            && format == self.atlas_format
            && self.atlases.len() == layout.atlases.len()
            && self
                .atlases
                .iter()
                .zip(&layout.atlases)
                .all(|(img, e)| [img.extent.width, img.extent.height, img.extent.depth] == *e);
        let mut change = LayoutChange::default();
        if !same_atlases {
            self.recreate_atlases(ctx, format, &layout.atlases)?;
            self.placed.clear();
            change.atlases_recreated = true;
        }
        let mut placed = HashSet::with_capacity(bricks.len());
        let mut copies = Vec::new();
        for (b, p) in bricks.iter().zip(&layout.placements) {
            let key = (b.cells, [p.atlas, p.offset[0], p.offset[1], p.offset[2]]);
            if self.placed.contains(&key) {
                change.bricks_kept += 1;
            } else {
                copies.push(BrickCopy {
                    sample_lo: b.cells.lo,
                    size: b.cells.sample_size(),
                    atlas: p.atlas,
                    offset: p.offset,
                });
            }
            placed.insert(key);
        }
        change.bricks_queued = copies.len();
        self.uploader.queue_bricks(volume.clone(), copies)?;
        self.placed = placed;
        self.volume = Some(volume);
        Ok(change)
    }

    fn recreate_atlases(
        &mut self,
        ctx: &Context,
        format: vk::Format,
        extents: &[[u32; 3]],
    ) -> Result<()> {
        let need = vk::FormatFeatureFlags::SAMPLED_IMAGE
            | vk::FormatFeatureFlags::SAMPLED_IMAGE_FILTER_LINEAR
            | vk::FormatFeatureFlags::TRANSFER_DST;
        // SAFETY: plain query on our physical device.
        let props = unsafe {
            ctx.instance
                .get_physical_device_format_properties(ctx.physical_device, format)
        };
        if !props.optimal_tiling_features.contains(need) {
            return Err(Error::Unsupported(format!(
                "{format:?} 3D textures with linear filtering"
            )));
        }
        for a in self.atlases.drain(..) {
            a.destroy(ctx);
        }
        self.atlas_states.clear();
        for (i, e) in extents.iter().enumerate() {
            let image = Image::create(
                ctx,
                &ImageDesc {
                    name: &format!("atlas {i}"),
                    image_type: vk::ImageType::TYPE_3D,
                    format,
                    extent: vk::Extent3D {
                        width: e[0],
                        height: e[1],
                        depth: e[2],
                    },
                    usage: vk::ImageUsageFlags::SAMPLED
                        | vk::ImageUsageFlags::TRANSFER_DST
                        | vk::ImageUsageFlags::TRANSFER_SRC,
                },
            )?;
            self.atlases.push(image);
            self.atlas_states.push(ImageState::Undefined);
        }
        self.atlas_format = format;
        self.recreate_descriptors(ctx)
    }

    fn recreate_descriptors(&mut self, ctx: &Context) -> Result<()> {
        // SAFETY: the pool is ours; the caller guarantees no pending frame uses its sets.
        unsafe {
            ctx.device
                .destroy_descriptor_pool(self.descriptor_pool, None)
        };
        self.descriptor_pool = vk::DescriptorPool::null();
        self.sets.clear();
        let n = self.atlases.len() as u32;
        if n == 0 {
            return Ok(());
        }
        let sizes = [vk::DescriptorPoolSize::default()
            .ty(vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
            .descriptor_count(2 * n)];
        let info = vk::DescriptorPoolCreateInfo::default()
            .max_sets(n)
            .pool_sizes(&sizes);
        // SAFETY: valid device and create info.
        self.descriptor_pool = unsafe { ctx.device.create_descriptor_pool(&info, None) }
            .vk("vkCreateDescriptorPool")?;
        ctx.name(self.descriptor_pool, "slice descriptors");
        let layouts = vec![self.pipeline.set_layout; n as usize];
        let info = vk::DescriptorSetAllocateInfo::default()
            .descriptor_pool(self.descriptor_pool)
            .set_layouts(&layouts);
        // SAFETY: the pool has room for exactly these sets.
        self.sets =
            unsafe { ctx.device.allocate_descriptor_sets(&info) }.vk("vkAllocateDescriptorSets")?;
        for (i, s) in self.sets.iter().enumerate() {
            ctx.name(*s, &format!("atlas {i} descriptors"));
        }
        self.write_descriptors(ctx);
        Ok(())
    }

    /// Points every set at its atlas and at the colormap (once both exist).
    fn write_descriptors(&self, ctx: &Context) {
        let Some(cm) = &self.colormap else {
            return;
        };
        let cm_sampler = match cm.interpolation {
            Interpolation::Linear => self.linear_sampler,
            Interpolation::Nearest => self.nearest_sampler,
        };
        for (set, atlas) in self.sets.iter().zip(&self.atlases) {
            let atlas_info = [vk::DescriptorImageInfo::default()
                .sampler(self.atlas_sampler)
                .image_view(atlas.view)
                .image_layout(vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL)];
            let cm_info = [vk::DescriptorImageInfo::default()
                .sampler(cm_sampler)
                .image_view(cm.image.view)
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
            // SAFETY: sets, views and samplers are ours and alive; no pending frame uses
            // the sets (the `set_*` contract).
            unsafe { ctx.device.update_descriptor_sets(&writes, &[]) };
        }
    }

    /// Sets the colormap. Only the colormap is uploaded again; its opacities are
    /// corrected for the current slice spacing (see [`Renderer::set_geometry`]).
    /// `unit_distance` is the reference distance d0 of the table's opacities
    /// ([`TransferFunction::unit_distance`] for the volume's spacing).
    pub fn set_colormap(
        &mut self,
        ctx: &Context,
        tf: &TransferFunction,
        unit_distance: f32,
    ) -> Result<()> {
        let table = tf.table();
        let max1d = ctx.properties.limits.max_image_dimension1_d as usize;
        if table.len() < 2 || table.len() > max1d {
            return Err(Error::invalid(
                "colormap",
                format!("{} entries (2 ..= {max1d} supported)", table.len()),
            ));
        }
        let (lo, hi) = tf.domain();
        if !(unit_distance.is_finite() && unit_distance > 0.0 && hi > lo) {
            return Err(Error::invalid(
                "colormap",
                "needs a positive unit distance and a non-empty domain",
            ));
        }
        let needs_image = self
            .colormap
            .as_ref()
            .is_none_or(|c| c.image.extent.width as usize != table.len());
        if needs_image {
            let image = Image::create(
                ctx,
                &ImageDesc {
                    name: "colormap",
                    image_type: vk::ImageType::TYPE_1D,
                    format: self.colormap_format,
                    extent: vk::Extent3D {
                        width: table.len() as u32,
                        height: 1,
                        depth: 1,
                    },
                    usage: vk::ImageUsageFlags::SAMPLED | vk::ImageUsageFlags::TRANSFER_DST,
                },
            )?;
            if let Some(old) = self.colormap.take() {
                old.image.destroy(ctx);
            }
            self.colormap = Some(Colormap {
                image,
                state: ImageState::Undefined,
                table: Vec::new(),
                domain: (lo, hi),
                interpolation: tf.interpolation(),
                unit_distance,
                corrected_for: f32::NAN,
            });
        }
        if let Some(cm) = self.colormap.as_mut() {
            cm.table = table.to_vec();
            cm.domain = (lo, hi);
            cm.interpolation = tf.interpolation();
            cm.unit_distance = unit_distance;
        }
        self.write_descriptors(ctx);
        self.queue_colormap();
        Ok(())
    }

    /// Converts the table (opacity corrected for the slice spacing) into texels and
    /// queues them.
    fn queue_colormap(&mut self) {
        let spacing = self.slice_spacing;
        let format = self.colormap_format;
        let Some(cm) = self.colormap.as_mut() else {
            return;
        };
        let ratio = spacing.map_or(1.0, |s| s / cm.unit_distance);
        cm.corrected_for = spacing.unwrap_or(f32::NAN);
        let mut texels = Vec::with_capacity(cm.table.len() * 16);
        for c in &cm.table {
            let rgba = [c[0], c[1], c[2], correct_alpha(c[3], ratio)];
            if format == vk::Format::R32G32B32A32_SFLOAT {
                texels.extend(rgba.iter().flat_map(|x| x.to_le_bytes()));
            } else {
                texels
                    .extend(rgba.iter().flat_map(|x| {
                        ((x.clamp(0.0, 1.0) * 65535.0).round() as u16).to_le_bytes()
                    }));
            }
        }
        self.uploader.queue_colormap(texels);
    }

    /// Sets this frame's slice polygons (back to front). When the slice spacing differs
    /// from the one the colormap was corrected for, the colormap is queued again.
    pub fn set_geometry(&mut self, ctx: &Context, geometry: &SliceGeometry) -> Result<()> {
        let n_atlases = self.atlases.len() as u32;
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
        self.slot = (self.slot + 1) % self.slots.len();
        let slot_index = self.slot;
        let slot = &mut self.slots[slot_index];
        let bytes: &[u8] = bytemuck::cast_slice(&geometry.vertices);
        if !bytes.is_empty() {
            let have = slot.vertices.as_ref().map_or(0, |b| b.size);
            if have < bytes.len() as u64 {
                let size = (bytes.len() as u64).next_power_of_two();
                let buffer = Buffer::create(
                    ctx,
                    &BufferDesc {
                        name: &format!("slice vertices {slot_index}"),
                        size,
                        usage: vk::BufferUsageFlags::VERTEX_BUFFER,
                        location: MemoryLocation::CpuToGpu,
                    },
                )?;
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
        let spacing = geometry.spacing;
        self.slice_spacing = Some(spacing);
        if self
            .colormap
            .as_ref()
            .is_some_and(|c| c.corrected_for != spacing)
        {
            self.queue_colormap();
        }
        Ok(())
    }

    /// True while uploads wait for [`Renderer::record_uploads`].
    pub fn has_pending_uploads(&self) -> bool {
        self.uploader.has_pending()
    }

    /// Records pending uploads (one staging-sized chunk; call again after the GPU
    /// finished it while `more` is true) and resets this frame's timestamps. Cheap when
    /// nothing is pending. Leaves atlases and colormap in `SHADER_READ_ONLY_OPTIMAL`.
    ///
    /// # Safety
    /// `cb` belongs to `ctx.device`, is recording, and is outside a render pass; the GPU
    /// has finished the command buffer of the previous `record_uploads` call, and no
    /// other command buffer that uses the timestamp queries is pending.
    pub unsafe fn record_uploads(
        &mut self,
        ctx: &Context,
        cb: vk::CommandBuffer,
    ) -> Result<ChunkStats> {
        let has_timestamps = self.query_pool != vk::QueryPool::null();
        // SAFETY: the caller's contract (outside a pass, queries not in use).
        unsafe {
            if has_timestamps {
                ctx.device.cmd_reset_query_pool(
                    cb,
                    self.query_pool,
                    self.query_base(),
                    QUERY_COUNT,
                );
            }
        }
        let slot = &mut self.slots[self.slot];
        slot.upload_stamped = false;
        slot.draw_stamped = false;
        let needs_transition = self.atlas_states.contains(&ImageState::Undefined)
            || self
                .colormap
                .as_ref()
                .is_some_and(|c| c.state == ImageState::Undefined);
        if !self.uploader.has_pending() && !needs_transition {
            return Ok(ChunkStats::default());
        }
        // SAFETY: the caller's contract.
        unsafe {
            if has_timestamps {
                ctx.device.cmd_write_timestamp(
                    cb,
                    vk::PipelineStageFlags::TOP_OF_PIPE,
                    self.query_pool,
                    self.query_base() + QUERY_UPLOAD_BEGIN,
                );
            }
        }
        let colormap = self.colormap.as_mut().map(|c| (&c.image, &mut c.state));
        // SAFETY: forwarded contract of `Uploader::record`.
        let stats = unsafe {
            self.uploader
                .record(ctx, cb, &self.atlases, &mut self.atlas_states, colormap)
        }?;
        // SAFETY: the caller's contract.
        unsafe {
            if has_timestamps {
                ctx.device.cmd_write_timestamp(
                    cb,
                    vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                    self.query_pool,
                    self.query_base() + QUERY_UPLOAD_END,
                );
                self.slots[self.slot].upload_stamped = true;
            }
        }
        Ok(stats)
    }

    /// Records the slice draws: one `vkCmdDraw` per [`DrawRange`], each with the
    /// descriptor set of its atlas. Sets viewport and scissor to `view.area`.
    ///
    /// # Safety
    /// `cb` belongs to `ctx.device` and is recording inside a render pass (or dynamic
    /// rendering) compatible with [`RendererDesc::target`]; `record_uploads` was
    /// recorded earlier in submission order (in this or an earlier, completed
    /// command buffer).
    pub unsafe fn record_draw(
        &mut self,
        ctx: &Context,
        cb: vk::CommandBuffer,
        view: &DrawView,
    ) -> Result<()> {
        if self.uploader.has_pending() {
            return Err(Error::invalid(
                "record_draw",
                "uploads are still pending; record_uploads until nothing is left",
            ));
        }
        let Some(cm) = &self.colormap else {
            return Err(Error::invalid("record_draw", "no colormap set"));
        };
        let (lo, hi) = cm.domain;
        let (scale, offset) = self
            .volume
            .as_ref()
            .map_or((1.0, 0.0), |v| v.texel_to_value());
        let push = SlicePushConstants {
            view_proj: view.view_proj.to_cols_array(),
            value_map: [scale, offset, lo, 1.0 / (hi - lo)],
            colormap: [cm.table.len() as f32, 0.0, 0.0, 0.0],
        };
        let has_timestamps = self.query_pool != vk::QueryPool::null();
        let a = view.area;
        // SAFETY: the caller's contract; every handle is ours and alive, draw ranges were
        // checked against the vertex count in `set_geometry`.
        unsafe {
            let d = &ctx.device;
            if has_timestamps {
                d.cmd_write_timestamp(
                    cb,
                    vk::PipelineStageFlags::TOP_OF_PIPE,
                    self.query_pool,
                    self.query_base() + QUERY_DRAW_BEGIN,
                );
            }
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
            let slot = &self.slots[self.slot];
            if let (Some(vb), false) = (&slot.vertices, slot.draws.is_empty()) {
                d.cmd_bind_pipeline(cb, vk::PipelineBindPoint::GRAPHICS, self.pipeline.raw);
                d.cmd_push_constants(
                    cb,
                    self.pipeline.layout,
                    vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT,
                    0,
                    bytemuck::bytes_of(&push),
                );
                d.cmd_bind_vertex_buffers(cb, 0, &[vb.raw], &[0]);
                let mut bound = None;
                for r in &slot.draws {
                    if r.vertex_count == 0 {
                        continue;
                    }
                    if bound != Some(r.atlas) {
                        d.cmd_bind_descriptor_sets(
                            cb,
                            vk::PipelineBindPoint::GRAPHICS,
                            self.pipeline.layout,
                            0,
                            &[self.sets[r.atlas as usize]],
                            &[],
                        );
                        bound = Some(r.atlas);
                    }
                    d.cmd_draw(cb, r.vertex_count, 1, r.first_vertex, 0);
                }
            }
            if has_timestamps {
                d.cmd_write_timestamp(
                    cb,
                    vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                    self.query_pool,
                    self.query_base() + QUERY_DRAW_END,
                );
                self.slots[self.slot].draw_stamped = true;
            }
        }
        Ok(())
    }

    fn query_base(&self) -> u32 {
        self.slot as u32 * QUERY_COUNT
    }

    /// The frame slot the last `set_geometry` moved to (0 .. frames_in_flight).
    pub fn current_slot(&self) -> usize {
        self.slot
    }

    /// Reads the timestamps of the current slot's frame. Call only after the GPU
    /// finished it (waits otherwise).
    pub fn read_timings(&self, ctx: &Context) -> Result<GpuTimings> {
        self.read_slot_timings(ctx, self.slot)
    }

    /// Reads the timestamps of the frame recorded in `slot`, valid until `set_geometry`
    /// comes back to that slot. Call only after the GPU finished it.
    pub fn read_slot_timings(&self, ctx: &Context, slot: usize) -> Result<GpuTimings> {
        let Some(state) = self.slots.get(slot) else {
            return Err(Error::invalid("frame slot", format!("{slot} out of range")));
        };
        let base = slot as u32 * QUERY_COUNT;
        let Some(period) = ctx.timestamp_period() else {
            return Ok(GpuTimings::default());
        };
        let mut t = GpuTimings::default();
        let mask = if ctx.timestamp_valid_bits >= 64 {
            u64::MAX
        } else {
            (1u64 << ctx.timestamp_valid_bits) - 1
        };
        let read = |first: u32| -> Result<f64> {
            let mut v = [0u64; 2];
            // SAFETY: queries `first..first+2` were written in a submitted command
            // buffer (`*_stamped`); WAIT blocks until they are available.
            unsafe {
                ctx.device.get_query_pool_results(
                    self.query_pool,
                    first,
                    &mut v,
                    vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
                )
            }
            .vk("vkGetQueryPoolResults")?;
            let ticks = (v[1] & mask).wrapping_sub(v[0] & mask) & mask;
            Ok(ticks as f64 * period * 1e-6)
        };
        if state.upload_stamped {
            t.upload_ms = Some(read(base + QUERY_UPLOAD_BEGIN)?);
        }
        if state.draw_stamped {
            t.draw_ms = Some(read(base + QUERY_DRAW_BEGIN)?);
        }
        Ok(t)
    }

    /// The atlas images (for readback tests and tools), in layout order.
    pub fn atlases(&self) -> &[Image] {
        &self.atlases
    }

    /// Vertices of the current slot's geometry.
    pub fn vertex_count(&self) -> u64 {
        self.slots[self.slot].vertex_count
    }

    /// Destroys everything in reverse order of creation. The GPU must be done with it.
    pub fn destroy(self, ctx: &Context) {
        for v in self.slots.into_iter().filter_map(|s| s.vertices) {
            v.destroy(ctx);
        }
        if let Some(c) = self.colormap {
            c.image.destroy(ctx);
        }
        for a in self.atlases {
            a.destroy(ctx);
        }
        self.uploader.destroy(ctx);
        // SAFETY: all ours; null handles (never created) are no-ops.
        unsafe {
            ctx.device
                .destroy_descriptor_pool(self.descriptor_pool, None);
            ctx.device.destroy_query_pool(self.query_pool, None);
            ctx.device.destroy_sampler(self.nearest_sampler, None);
            ctx.device.destroy_sampler(self.linear_sampler, None);
            ctx.device.destroy_sampler(self.atlas_sampler, None);
        }
        self.pipeline.destroy(ctx);
    }
}

/// RGBA32F when the device filters it linearly, else RGBA16 unorm.
fn pick_colormap_format(ctx: &Context) -> Result<vk::Format> {
    let need = vk::FormatFeatureFlags::SAMPLED_IMAGE
        | vk::FormatFeatureFlags::SAMPLED_IMAGE_FILTER_LINEAR
        | vk::FormatFeatureFlags::TRANSFER_DST;
    for f in [
        vk::Format::R32G32B32A32_SFLOAT,
        vk::Format::R16G16B16A16_UNORM,
    ] {
        // SAFETY: plain query on our physical device.
        let p = unsafe {
            ctx.instance
                .get_physical_device_format_properties(ctx.physical_device, f)
        };
        if p.optimal_tiling_features.contains(need) {
            return Ok(f);
        }
    }
    Err(Error::Unsupported(
        "no linearly filterable RGBA format for the colormap".into(),
    ))
}
