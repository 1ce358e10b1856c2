//! The embeddable renderer: [`AtlasResidency`] (atlas images and the placement table),
//! a [`StreamingUploader`] (ring of staging chunks), [`SliceDraw`] (pipeline, descriptor
//! sets, per-frame vertex ring), the colormap, a timeline semaphore and the deferred
//! release of replaced objects. It never owns the host's command buffers, render targets
//! or queue, and never submits.
//!
//! Per frame the host:
//! 1. calls [`Renderer::poll`] (learns which copies completed, frees what the device
//!    is done with) and slices the bricks [`Renderer::drawable`] says are complete
//!    ([`crate::core::frame::slice_frame`]), then [`Renderer::set_geometry`];
//! 2. may call [`Renderer::record_uploads`] outside a render pass (one staging chunk);
//! 3. calls [`Renderer::record_draw`] inside its pass — independent of step 2, in the
//!    same or another command buffer submitted later on the same queue;
//! 4. calls [`Renderer::end_submission`] and signals the returned timeline value in the
//!    submission that carries the commands of steps 2–3.
//!
//! For MIP / minIP ([`RendererDesc::blend`], SPEC §12) step 3 is two calls:
//! [`Renderer::record_values`] *outside* the host's pass (the slices into the
//! renderer's own value target, see [`super::projection`]), then
//! [`Renderer::record_draw`] inside it (one full-screen resolve triangle), both in the
//! same submission.
//!
//! The opacity correction for the slice spacing happens in the fragment shader (a push
//! constant), so moving the camera uploads nothing; the colormap is uploaded only when
//! [`Renderer::set_colormap`] changes it.

use std::sync::Arc;

use ash::vk;

use super::atlas::{AtlasResidency, LayoutChange};
use super::barrier::ImageState;
use super::context::Context;
use super::error::{Error, Result, VkResultExt};
use super::image::{Image, ImageDesc};
use super::pipeline::{
    PipelineKind, RenderTarget, ResolvePushConstants, ShadePush, SlicePushConstants,
};
use super::projection::{self, Projection};
use super::release::{DeferredRelease, Garbage};
use super::slices::SliceDraw;
use super::stream::{ChunkStats, StreamDesc, StreamingUploader};
use super::timeline::Timeline;
use crate::core::shade::{NormalMatrix, Shading};
use crate::core::{
    AtlasLayout, Blend, Brick, Interpolation, PackOptions, SliceGeometry, TransferFunction, Volume,
};

/// How to build a [`Renderer`].
#[derive(Clone, Copy, Debug)]
pub struct RendererDesc {
    /// What the pipeline draws into.
    pub target: RenderTarget,
    /// Staging ring knobs (chunk size and count, parallel gather).
    pub stream: StreamDesc,
    /// Frames the host keeps in flight (≥ 1). Each has its own vertex buffer and
    /// timestamps; [`Renderer::set_geometry`] moves to the next one and waits until the
    /// device finished the frame that used it last.
    pub frames_in_flight: u32,
    /// Composite, or a projection (MIP / minIP: the renderer then owns a one-channel
    /// float value target and the host calls [`Renderer::record_values`] before
    /// [`Renderer::record_draw`]; depth-tested targets are refused).
    pub blend: Blend,
}

impl RendererDesc {
    /// Dynamic rendering into `color_format`, one sample, no depth, default staging,
    /// composite.
    pub fn dynamic(color_format: vk::Format) -> Self {
        RendererDesc {
            target: RenderTarget::dynamic(color_format),
            stream: StreamDesc::default(),
            frames_in_flight: 1,
            blend: Blend::Composite,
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

/// GPU times in milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GpuTimings {
    /// Copy time of the upload chunks that completed since the last read.
    pub upload_ms: Option<f64>,
    /// The draws of the frame slot read.
    pub draw_ms: Option<f64>,
}

/// The timeline value a host must signal.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SubmitSignal {
    /// The renderer's timeline semaphore.
    pub semaphore: vk::Semaphore,
    /// The value to signal.
    pub value: u64,
}

impl SubmitSignal {
    /// As a `VkSemaphoreSubmitInfo` for `vkQueueSubmit2` (all commands).
    pub fn submit_info(&self) -> vk::SemaphoreSubmitInfo<'static> {
        vk::SemaphoreSubmitInfo::default()
            .semaphore(self.semaphore)
            .value(self.value)
            .stage_mask(vk::PipelineStageFlags2::ALL_COMMANDS)
    }
}

struct Colormap {
    image: Image,
    state: ImageState,
    entries: u32,
    /// Rows: 1 (a 1-D image), or one per channel of a stack (a 2-D image).
    rows: u32,
    domain: (f32, f32),
    interpolation: Interpolation,
    unit_distance: f32,
}

/// Most negative log-transmittance stored (opacity up to 1 − 2⁻²⁴).
const LOG_T_MAX: f32 = 24.0;

/// Two timestamps per staging chunk, then two per frame slot.
const QUERIES_PER: u32 = 2;

/// Atlas residency, streaming uploads, slice drawing and the colormap of one volume.
pub struct Renderer {
    draw: SliceDraw,
    residency: AtlasResidency,
    uploader: StreamingUploader,
    colormap: Option<Colormap>,
    colormap_format: vk::Format,
    timeline: Timeline,
    release: DeferredRelease,
    completed: u64,
    bindings_dirty: bool,
    query_pool: vk::QueryPool,
    /// Per chunk: timestamps written and not yet read.
    chunk_stamped: Vec<bool>,
    /// Per slot: draw timestamps reset on the host / written.
    slot_reset: Vec<bool>,
    slot_stamped: Vec<bool>,
    upload_gpu_ms: f64,
    upload_timed: bool,
    /// MIP / minIP: the value target and the resolve pass.
    projection: Option<Projection>,
    /// The submission (timeline value) whose values were recorded, and whether any
    /// were drawn.
    values_for: Option<(u64, bool)>,
    /// Headlight shading ([`Renderer::set_shading`]); zero: off.
    shade: ShadePush,
    /// Channels of the current volume: 1, or 2–4 for a stack ([`Renderer::set_channels`]).
    channels: u32,
}

impl Renderer {
    /// Creates pipeline, samplers, the staging ring, the timeline and the query pool;
    /// a failure destroys what was made.
    pub fn new(ctx: &Context, desc: &RendererDesc) -> Result<Renderer> {
        let draw = match projection::blend_op(desc.blend) {
            None => SliceDraw::new(
                ctx,
                &desc.target,
                desc.frames_in_flight,
                PipelineKind::Composite,
            )?,
            Some(op) => {
                projection::check_support(ctx)?;
                SliceDraw::new(
                    ctx,
                    &RenderTarget::dynamic(projection::VALUE_FORMAT),
                    desc.frames_in_flight,
                    PipelineKind::Values(op),
                )?
            }
        };
        let uploader = match StreamingUploader::new(ctx, desc.stream) {
            Ok(u) => u,
            Err(e) => {
                draw.destroy(ctx);
                return Err(e);
            }
        };
        let timeline = match Timeline::create(ctx, "sparsevol timeline") {
            Ok(t) => t,
            Err(e) => {
                uploader.destroy(ctx);
                draw.destroy(ctx);
                return Err(e);
            }
        };
        let chunks = desc.stream.chunk_count as usize;
        let slots = draw.slot_count();
        let mut r = Renderer {
            draw,
            residency: AtlasResidency::default(),
            uploader,
            colormap: None,
            colormap_format: vk::Format::UNDEFINED,
            timeline,
            release: DeferredRelease::default(),
            completed: 0,
            bindings_dirty: false,
            query_pool: vk::QueryPool::null(),
            chunk_stamped: vec![false; chunks],
            slot_reset: vec![false; slots],
            slot_stamped: vec![false; slots],
            upload_gpu_ms: 0.0,
            upload_timed: false,
            projection: None,
            values_for: None,
            shade: ShadePush::default(),
            channels: 1,
        };
        match r.create_rest(ctx, desc) {
            Ok(()) => Ok(r),
            Err(e) => {
                // SAFETY: nothing was submitted.
                unsafe { r.destroy(ctx) };
                Err(e)
            }
        }
    }

    fn create_rest(&mut self, ctx: &Context, desc: &RendererDesc) -> Result<()> {
        self.colormap_format = pick_colormap_format(ctx)?;
        if desc.blend.is_projection() {
            self.projection = Some(Projection::new(ctx, &desc.target, desc.blend)?);
        }
        if ctx.timestamp_period().is_some() {
            let n = (self.chunk_stamped.len() + self.slot_reset.len()) as u32 * QUERIES_PER;
            let info = vk::QueryPoolCreateInfo::default()
                .query_type(vk::QueryType::TIMESTAMP)
                .query_count(n);
            // SAFETY: valid device and create info.
            self.query_pool =
                unsafe { ctx.device().create_query_pool(&info, None) }.vk("vkCreateQueryPool")?;
            ctx.name(self.query_pool, "sparsevol timestamps");
            // SAFETY: hostQueryReset is enabled; nothing uses the pool yet.
            unsafe { ctx.device().reset_query_pool(self.query_pool, 0, n) };
        }
        Ok(())
    }

    /// The timeline semaphore hosts signal (see [`Renderer::end_submission`]).
    pub fn timeline_semaphore(&self) -> vk::Semaphore {
        self.timeline.raw()
    }

    /// Ends the current submission: returns the timeline value the host must signal in
    /// the submission carrying everything recorded since the previous call (also when
    /// nothing was recorded). Values must be signalled in order, each exactly once.
    pub fn end_submission(&mut self) -> SubmitSignal {
        SubmitSignal {
            semaphore: self.timeline.raw(),
            value: self.timeline.advance(),
        }
    }

    /// Reads the timeline: bricks whose copies completed become drawable, upload
    /// timestamps of completed chunks are read, parked objects the device is done with
    /// are destroyed. Cheap; call once per frame.
    pub fn poll(&mut self, ctx: &Context) -> Result<()> {
        self.completed = self.timeline.completed(ctx)?;
        self.residency.completed(self.completed);
        self.release.collect(ctx, self.completed);
        self.harvest_upload_times(ctx)?;
        // After the timestamps of finished chunks were read (they index the ring).
        self.uploader.trim(ctx, self.completed);
        Ok(())
    }

    /// Blocks until the timeline reaches `value` (a value from
    /// [`Renderer::end_submission`]; 0 returns at once).
    pub fn wait_for(&self, ctx: &Context, value: u64) -> Result<()> {
        self.timeline.wait(ctx, value)
    }

    /// Signals `value` from the host: for a host whose submission carrying that value
    /// failed, so that nothing waits for it forever. Logged when it fails.
    pub fn signal_on_host(&self, ctx: &Context, value: u64) {
        let info = vk::SemaphoreSignalInfo::default()
            .semaphore(self.timeline.raw())
            .value(value);
        // SAFETY: our timeline; `value` was handed out and is not signalled by any
        // pending submission (the caller's submit failed).
        if let Err(e) = unsafe { ctx.device().signal_semaphore(&info) } {
            ctx.validation_log()
                .push(format!("[renderer] host signal of {value} failed: {e}"));
        }
    }

    /// Blocks until every submission handed out so far completed, then polls.
    pub fn wait_all(&mut self, ctx: &Context) -> Result<()> {
        let last = self.timeline.pending().saturating_sub(1);
        self.timeline.wait(ctx, last)?;
        self.poll(ctx)
    }

    /// Blocks until the oldest chunk in flight is free (the host's ring is full).
    pub fn wait_for_staging(&mut self, ctx: &Context) -> Result<()> {
        if let Some(t) = self.uploader.oldest_in_flight(self.completed) {
            self.timeline.wait(ctx, t)?;
        }
        self.poll(ctx)
    }

    fn harvest_upload_times(&mut self, ctx: &Context) -> Result<()> {
        if self.query_pool == vk::QueryPool::null() {
            return Ok(());
        }
        for i in 0..self.chunk_stamped.len() {
            if self.chunk_stamped[i] && self.uploader.chunk_tag(i) <= self.completed {
                self.upload_gpu_ms += self.read_pair(ctx, i as u32 * QUERIES_PER)?;
                self.upload_timed = true;
                self.chunk_stamped[i] = false;
                // SAFETY: the chunk's submission completed; host reset is enabled.
                unsafe {
                    ctx.device().reset_query_pool(
                        self.query_pool,
                        i as u32 * QUERIES_PER,
                        QUERIES_PER,
                    )
                };
            }
        }
        Ok(())
    }

    fn read_pair(&self, ctx: &Context, first: u32) -> Result<f64> {
        let Some(period) = ctx.timestamp_period() else {
            return Ok(0.0);
        };
        let mask = if ctx.timestamp_valid_bits() >= 64 {
            u64::MAX
        } else {
            (1u64 << ctx.timestamp_valid_bits()) - 1
        };
        let mut v = [0u64; 2];
        // SAFETY: both queries were written in a submission that completed.
        unsafe {
            ctx.device().get_query_pool_results(
                self.query_pool,
                first,
                &mut v,
                vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
            )
        }
        .vk("vkGetQueryPoolResults")?;
        let ticks = (v[1] & mask).wrapping_sub(v[0] & mask) & mask;
        Ok(ticks as f64 * period * 1e-6)
    }

    fn slot_query(&self, slot: usize) -> u32 {
        (self.chunk_stamped.len() + slot) as u32 * QUERIES_PER
    }

    /// The colormap-change path: a new brick set of `volume`, placed by
    /// [`crate::core::pack::repack`] against the current placement table so surviving
    /// bricks keep their place and their upload state. `opts.texel_bytes` is taken from
    /// the volume and `opts.max_extent` is capped at the device limit.
    pub fn set_bricks(
        &mut self,
        ctx: &Context,
        volume: Arc<Volume>,
        bricks: &[Brick],
        opts: PackOptions,
    ) -> Result<LayoutChange> {
        let mut opts = opts;
        opts.max_extent = opts
            .max_extent
            .min(ctx.properties().limits.max_image_dimension3_d);
        self.use_channels(ctx, &[])?;
        self.uploader.check_fits(&volume, bricks, opts.margin)?;
        let after = self.timeline.pending();
        let (change, copies) =
            self.residency
                .repack(ctx, &mut self.release, after, volume.clone(), bricks, opts)?;
        self.after_layout_change(volume, change, copies)
    }

    /// Sets the volume and its bricks as placed by `layout`. Bricks that keep their
    /// cells and place in atlases of unchanged extents keep their upload state; the rest
    /// is queued.
    pub fn set_volume(
        &mut self,
        ctx: &Context,
        volume: Arc<Volume>,
        bricks: &[Brick],
        layout: &AtlasLayout,
    ) -> Result<LayoutChange> {
        self.use_channels(ctx, &[])?;
        self.set_volume_layout(ctx, volume, bricks, layout)
    }

    /// [`Renderer::set_volume`] for a stack of 1–4 channels ([`crate::core::channels`]):
    /// one atlas with a component per channel (R, RG or RGBA, 8 or 16 bits; three
    /// channels padded to four), drawn with one colormap per channel
    /// ([`Renderer::set_channel_colormaps`]), the channels added as densities.
    /// Composite only; `layout.texel_bytes` counts every component. All volumes must
    /// have channel 0's dims and voxel type, and be u8 or u16 (f32 stacks would need
    /// a value mapping per channel).
    pub fn set_channels(
        &mut self,
        ctx: &Context,
        volumes: &[Arc<Volume>],
        bricks: &[Brick],
        layout: &AtlasLayout,
    ) -> Result<LayoutChange> {
        let Some((first, more)) = volumes.split_first() else {
            return Err(Error::invalid("channels", "no volume given"));
        };
        if let Some(m) = crate::core::channels::count_problem(volumes.len()) {
            return Err(Error::invalid("channels", m));
        }
        if more
            .iter()
            .any(|v| v.dims() != first.dims() || v.voxel_type() != first.voxel_type())
        {
            return Err(Error::invalid(
                "channels",
                "every channel needs channel 0's dims and voxel type",
            ));
        }
        if !more.is_empty() {
            if first.voxel_type() == crate::core::VoxelType::F32 {
                return Err(Error::Unsupported(
                    "f32 stacks on the GPU (u8 and u16 channels are supported)".into(),
                ));
            }
            if self.projection.is_some() {
                return Err(Error::Unsupported(
                    "MIP/minIP of a stack (composite only)".into(),
                ));
            }
        }
        self.use_channels(ctx, more)?;
        self.set_volume_layout(ctx, first.clone(), bricks, layout)
    }

    /// Configures atlas components, the uploader's further channels and the slice
    /// pipeline for channel 0 plus `more`.
    fn use_channels(&mut self, ctx: &Context, more: &[Arc<Volume>]) -> Result<()> {
        let n = 1 + more.len();
        if n > 1 {
            self.draw.enable_channels(ctx)?;
        }
        self.draw.use_channels(n > 1);
        self.residency
            .set_components(crate::core::channels::atlas_components(n) as u32);
        self.uploader.set_more_channels(more.to_vec());
        if self.channels != n as u32 {
            self.bindings_dirty = true;
        }
        self.channels = n as u32;
        Ok(())
    }

    fn set_volume_layout(
        &mut self,
        ctx: &Context,
        volume: Arc<Volume>,
        bricks: &[Brick],
        layout: &AtlasLayout,
    ) -> Result<LayoutChange> {
        self.uploader.check_fits(&volume, bricks, layout.margin)?;
        let after = self.timeline.pending();
        let (change, copies) = self.residency.set_layout(
            ctx,
            &mut self.release,
            after,
            volume.clone(),
            bricks,
            layout,
        )?;
        self.after_layout_change(volume, change, copies)
    }

    fn after_layout_change(
        &mut self,
        volume: Arc<Volume>,
        change: LayoutChange,
        copies: Vec<super::stream::BrickCopy>,
    ) -> Result<LayoutChange> {
        // Cannot fail: every brick was checked against the chunk size before the table
        // changed.
        self.uploader.queue_bricks(volume, copies)?;
        if change.atlases_recreated {
            self.bindings_dirty = true;
        }
        self.draw.clear_geometry();
        Ok(change)
    }

    /// Sets the colormap; it is uploaded once (opacity is corrected per frame in the
    /// shader). `unit_distance` is the reference distance d0 of the table's opacities
    /// ([`TransferFunction::unit_distance`] for the volume's spacing).
    pub fn set_colormap(
        &mut self,
        ctx: &Context,
        tf: &TransferFunction,
        unit_distance: f32,
    ) -> Result<()> {
        self.set_colormap_rows(ctx, &[tf], unit_distance)
    }

    /// The colormaps of a stack's channels (after [`Renderer::set_channels`]), one row
    /// each of one 2-D image; they must share domain, entry count and interpolation
    /// (build them over the stack's common range).
    pub fn set_channel_colormaps(
        &mut self,
        ctx: &Context,
        tfs: &[&TransferFunction],
        unit_distance: f32,
    ) -> Result<()> {
        if tfs.len() != self.channels as usize {
            return Err(Error::invalid(
                "colormap",
                format!("{} colormaps for {} channels", tfs.len(), self.channels),
            ));
        }
        let first = tfs[0];
        if tfs.iter().any(|t| {
            t.domain() != first.domain()
                || t.table().len() != first.table().len()
                || t.interpolation() != first.interpolation()
        }) {
            return Err(Error::invalid(
                "colormap",
                "the channels' colormaps must share domain, entries and interpolation",
            ));
        }
        self.set_colormap_rows(ctx, tfs, unit_distance)
    }

    fn set_colormap_rows(
        &mut self,
        ctx: &Context,
        tfs: &[&TransferFunction],
        unit_distance: f32,
    ) -> Result<()> {
        let tf = tfs[0];
        let rows = tfs.len() as u32;
        let table = tf.table();
        let max1d = ctx.properties().limits.max_image_dimension1_d as usize;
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
        // Opacity is stored as log-transmittance τ = log2(1 − a) (≥ −LOG_T_MAX), so the
        // shader's correction `1 − (1 − a)^(Δ/d₀)` is one exp2 per fragment: 1 − 2^(τΔ/d₀).
        // The unorm fallback stores −τ / LOG_T_MAX.
        let f32_format = self.colormap_format == vk::Format::R32G32B32A32_SFLOAT;
        let mut texels = Vec::with_capacity(table.len() * 16 * tfs.len());
        for c in tfs.iter().flat_map(|t| t.table()) {
            let tau = (1.0 - c[3].clamp(0.0, 1.0)).log2().max(-LOG_T_MAX);
            if f32_format {
                let v = [c[0], c[1], c[2], tau];
                texels.extend(v.iter().flat_map(|x| x.to_le_bytes()));
            } else {
                let v = [c[0], c[1], c[2], -tau / LOG_T_MAX];
                texels
                    .extend(v.iter().flat_map(|x| {
                        ((x.clamp(0.0, 1.0) * 65535.0).round() as u16).to_le_bytes()
                    }));
            }
        }
        self.uploader.queue_colormap(texels)?;
        let needs_image = self
            .colormap
            .as_ref()
            .is_none_or(|c| c.entries as usize != table.len() || c.rows != rows);
        if needs_image {
            let image = Image::create(
                ctx,
                &ImageDesc {
                    name: "colormap",
                    image_type: if rows == 1 {
                        vk::ImageType::TYPE_1D
                    } else {
                        vk::ImageType::TYPE_2D
                    },
                    format: self.colormap_format,
                    extent: vk::Extent3D {
                        width: table.len() as u32,
                        height: rows,
                        depth: 1,
                    },
                    usage: vk::ImageUsageFlags::SAMPLED | vk::ImageUsageFlags::TRANSFER_DST,
                },
            )?;
            if let Some(old) = self.colormap.take() {
                self.release
                    .push(self.timeline.pending(), Garbage::Image(old.image));
            }
            self.colormap = Some(Colormap {
                image,
                state: ImageState::Undefined,
                entries: table.len() as u32,
                rows,
                domain: (lo, hi),
                interpolation: tf.interpolation(),
                unit_distance,
            });
            self.bindings_dirty = true;
        }
        if let Some(cm) = self.colormap.as_mut() {
            if cm.interpolation != tf.interpolation() {
                self.bindings_dirty = true;
            }
            cm.domain = (lo, hi);
            cm.interpolation = tf.interpolation();
            cm.unit_distance = unit_distance;
        }
        Ok(())
    }

    /// The current bricks, in the order given to `set_bricks` / `set_volume`.
    pub fn bricks(&self) -> &[Brick] {
        self.residency.bricks()
    }

    /// The current placement table.
    pub fn layout(&self) -> &AtlasLayout {
        self.residency.layout()
    }

    /// Per brick: true when its texels are on the device (see [`super::atlas`] for the
    /// drawing rule). Updated by [`Renderer::poll`].
    pub fn drawable(&self) -> &[bool] {
        self.residency.drawable()
    }

    /// Objects replaced while in flight and not destroyed yet (see [`super::release`]).
    pub fn parked(&self) -> usize {
        self.release.len()
    }

    /// True when every brick is drawable and nothing waits to be recorded.
    pub fn is_complete(&self) -> bool {
        self.residency.complete() && !self.uploader.has_pending()
    }

    /// Sets this frame's slice polygons (back to front): moves to the next frame slot,
    /// waiting until the device finished the frame that used it last.
    pub fn set_geometry(&mut self, ctx: &Context, geometry: &SliceGeometry) -> Result<()> {
        let n = self.residency.atlases().len() as u32;
        self.draw.set_geometry(ctx, &self.timeline, geometry, n)?;
        let slot = self.draw.slot();
        self.slot_stamped[slot] = false;
        self.slot_reset[slot] = false;
        if self.query_pool != vk::QueryPool::null() {
            // SAFETY: the slot's last frame completed (waited in set_geometry).
            unsafe {
                ctx.device()
                    .reset_query_pool(self.query_pool, self.slot_query(slot), QUERIES_PER)
            };
            self.slot_reset[slot] = true;
        }
        Ok(())
    }

    /// True while uploads wait for [`Renderer::record_uploads`].
    pub fn has_pending_uploads(&self) -> bool {
        self.uploader.has_pending()
    }

    /// The uploader's knobs (chunk size after clamping).
    pub fn stream(&self) -> StreamDesc {
        self.uploader.desc()
    }

    /// Staging bytes allocated now (chunks are made on demand and released by
    /// [`Renderer::poll`] once a set finished uploading).
    pub fn staging_bytes(&self) -> u64 {
        self.uploader.staging_bytes()
    }

    fn rebind_if_needed(&mut self, ctx: &Context) -> Result<()> {
        if !self.bindings_dirty {
            return Ok(());
        }
        let Some(cm) = &self.colormap else {
            return Ok(());
        };
        let after = self.timeline.pending();
        self.draw.rebind(
            ctx,
            &mut self.release,
            after,
            self.residency.atlases(),
            &cm.image,
            cm.interpolation,
        )?;
        self.bindings_dirty = false;
        Ok(())
    }

    /// Records one staging chunk of pending uploads (nothing when nothing is pending,
    /// or when every chunk is still in flight: [`ChunkStats::ring_full`]). Leaves atlases
    /// and colormap in `SHADER_READ_ONLY_OPTIMAL`. An error leaves the queue unchanged.
    ///
    /// # Safety
    /// `cb` belongs to `ctx.device()`, is recording, is outside a render pass, and is
    /// submitted on `ctx.queue()` after every command buffer of earlier `record_*` calls,
    /// in the submission that signals the value of the next [`Renderer::end_submission`].
    pub unsafe fn record_uploads(
        &mut self,
        ctx: &Context,
        cb: vk::CommandBuffer,
    ) -> Result<ChunkStats> {
        self.rebind_if_needed(ctx)?;
        let tag = self.timeline.pending();
        let chunk = self.uploader.free_chunk(self.completed);
        // Timed only when the chunk will certainly receive copies (a recorded pair of
        // timestamps is read back once the chunk's submission completed).
        let timed = self.query_pool != vk::QueryPool::null()
            && chunk.is_some()
            && self.uploader.has_pending();
        let q = chunk.map_or(0, |c| c as u32 * QUERIES_PER);
        // SAFETY: the caller's contract; the chunk's queries were reset on the host
        // after its last submission completed (or at creation).
        unsafe {
            if timed {
                ctx.device().cmd_write_timestamp2(
                    cb,
                    vk::PipelineStageFlags2::NONE,
                    self.query_pool,
                    q,
                );
            }
        }
        let colormap = self.colormap.as_mut().map(|c| (&c.image, &mut c.state));
        // SAFETY: forwarded contract.
        let stats = unsafe {
            self.uploader.record(
                ctx,
                cb,
                self.completed,
                tag,
                self.residency.atlases_mut(),
                colormap,
            )
        };
        // SAFETY: the caller's contract; ends the pair begun above.
        unsafe {
            if timed {
                ctx.device().cmd_write_timestamp2(
                    cb,
                    vk::PipelineStageFlags2::ALL_COMMANDS,
                    self.query_pool,
                    q + 1,
                );
                if let Some(c) = chunk {
                    self.chunk_stamped[c] = true;
                }
            }
        }
        let stats = stats?;
        self.residency.recorded(&stats.finished, tag);
        Ok(stats)
    }

    /// Records the current slot's slice draws, opacity corrected for its slice spacing.
    /// Draws nothing while no colormap has been recorded for upload yet. For MIP /
    /// minIP it records the resolve instead (one full-screen triangle over `view.area`,
    /// blended over what the host drew), and is an error unless
    /// [`Renderer::record_values`] with the same area extent came earlier in the same
    /// submission.
    ///
    /// # Safety
    /// `cb` belongs to `ctx.device()` and is recording inside a render pass (or dynamic
    /// rendering) compatible with [`RendererDesc::target`], and is submitted on
    /// `ctx.queue()` after the command buffers of earlier `record_uploads` calls, in the
    /// submission signalling the value of the next [`Renderer::end_submission`]. The
    /// geometry was sliced from bricks [`Renderer::drawable`] reported after the last
    /// brick-set change.
    pub unsafe fn record_draw(
        &mut self,
        ctx: &Context,
        cb: vk::CommandBuffer,
        view: &DrawView,
    ) -> Result<()> {
        if self.projection.is_some() {
            // SAFETY: forwarded contract.
            return unsafe { self.record_resolve(ctx, cb, view) };
        }
        let Some(push) = self.slice_push(view)? else {
            // Not recorded for upload yet: nothing can be sampled.
            return Ok(());
        };
        let slot = self.draw.slot();
        let timed = self.slot_reset[slot] && !self.slot_stamped[slot];
        let q = self.slot_query(slot);
        let tag = self.timeline.pending();
        // SAFETY: the caller's contract; the slot's queries were reset in set_geometry.
        unsafe {
            if timed {
                ctx.device().cmd_write_timestamp2(
                    cb,
                    vk::PipelineStageFlags2::NONE,
                    self.query_pool,
                    q,
                );
            }
            self.draw.record(ctx, cb, view.area, &push, tag);
            if timed {
                ctx.device().cmd_write_timestamp2(
                    cb,
                    vk::PipelineStageFlags2::ALL_COMMANDS,
                    self.query_pool,
                    q + 1,
                );
                self.slot_stamped[slot] = true;
            }
        }
        Ok(())
    }

    /// The blend mode the renderer was built for.
    pub fn blend(&self) -> Blend {
        self.projection
            .as_ref()
            .map_or(Blend::Composite, |p| p.blend())
    }

    /// MIP / minIP: records the current slot's slices into the renderer's value target
    /// (blend op MAX / MIN), which follows `view.area`'s extent: barrier, dynamic
    /// rendering cleared to the blend op's identity, slices, end, barrier to
    /// fragment-shader read (see [`super::projection`]). Records nothing while no
    /// colormap has been recorded for upload yet (the following `record_draw` then
    /// draws nothing). The draw's GPU time is measured here.
    ///
    /// # Safety
    /// `cb` belongs to `ctx.device()`, is recording *outside* any render pass, and is
    /// submitted on `ctx.queue()` after the command buffers of earlier
    /// `record_uploads` calls, in the submission signalling the value of the next
    /// [`Renderer::end_submission`] — the same submission as the `record_draw` of
    /// this frame, which comes after it. The geometry was sliced from bricks
    /// [`Renderer::drawable`] reported after the last brick-set change.
    pub unsafe fn record_values(
        &mut self,
        ctx: &Context,
        cb: vk::CommandBuffer,
        view: &DrawView,
    ) -> Result<()> {
        if self.projection.is_none() {
            return Err(Error::invalid(
                "record_values",
                "the renderer was built for composite blending",
            ));
        }
        let tag = self.timeline.pending();
        self.values_for = Some((tag, false));
        let Some(push) = self.slice_push(view)? else {
            return Ok(());
        };
        let (Some(cm), Some(proj)) = (&self.colormap, self.projection.as_mut()) else {
            return Ok(());
        };
        let sampler = self.draw.colormap_sampler(cm.interpolation);
        let slot = self.draw.slot();
        let timed = self.slot_reset[slot] && !self.slot_stamped[slot];
        let q = (self.chunk_stamped.len() + slot) as u32 * QUERIES_PER;
        proj.prepare(
            ctx,
            &mut self.release,
            tag,
            view.area.extent,
            cm.image.view,
            sampler,
        )?;
        // SAFETY: the caller's contract (outside a pass); begin/end pair up below; the
        // slot's queries were reset in set_geometry.
        unsafe {
            if timed {
                ctx.device().cmd_write_timestamp2(
                    cb,
                    vk::PipelineStageFlags2::NONE,
                    self.query_pool,
                    q,
                );
            }
            if proj.begin_values(ctx, cb) {
                if let Some(area) = proj.values_area() {
                    self.draw.record(ctx, cb, area, &push, tag);
                }
                proj.end_values(ctx, cb);
            }
            if timed {
                ctx.device().cmd_write_timestamp2(
                    cb,
                    vk::PipelineStageFlags2::ALL_COMMANDS,
                    self.query_pool,
                    q + 1,
                );
                self.slot_stamped[slot] = true;
            }
        }
        self.values_for = Some((tag, true));
        Ok(())
    }

    /// The projection's resolve into the host's pass.
    ///
    /// # Safety
    /// As [`Renderer::record_draw`].
    unsafe fn record_resolve(
        &mut self,
        ctx: &Context,
        cb: vk::CommandBuffer,
        view: &DrawView,
    ) -> Result<()> {
        let tag = self.timeline.pending();
        match self.values_for {
            Some((t, drawn)) if t == tag => {
                if !drawn {
                    return Ok(());
                }
            }
            _ => {
                return Err(Error::invalid(
                    "record_draw",
                    "a MIP/minIP frame needs record_values earlier in the same submission",
                ));
            }
        }
        let (Some(cm), Some(proj)) = (&self.colormap, &self.projection) else {
            return Ok(());
        };
        let same = proj
            .values_area()
            .is_some_and(|a| a.extent == view.area.extent);
        if !proj.ready() || !same {
            return Err(Error::invalid(
                "record_draw",
                "the draw area differs from the one given to record_values",
            ));
        }
        let (lo, hi) = cm.domain;
        let push = ResolvePushConstants {
            value_map: [0.0, 0.0, lo, 1.0 / (hi - lo)],
            colormap: [cm.entries as f32, 1.0, self.tau_scale(), 0.0],
            area: [
                view.area.offset.x as f32,
                view.area.offset.y as f32,
                if proj.blend() == Blend::Mip {
                    1.0
                } else {
                    -1.0
                },
                0.0,
            ],
        };
        // SAFETY: the caller's contract; the values were recorded earlier in this
        // submission and left in fragment-shader read.
        unsafe { proj.record_resolve(ctx, cb, view.area, &push) };
        Ok(())
    }

    /// Texel alpha → log-transmittance (see `set_colormap`).
    fn tau_scale(&self) -> f32 {
        if self.colormap_format == vk::Format::R32G32B32A32_SFLOAT {
            1.0
        } else {
            -LOG_T_MAX
        }
    }

    /// Headlight shading of composite slices ([`crate::core::shade`]), or `None` for
    /// none. Takes effect at the next draw (a push constant: no upload). Shading reads
    /// one ghost texel around each brick, so the bricks must be placed with
    /// `PackOptions::margin` 1 (checked at each draw). `normal_from_voxel` turns the
    /// index-space gradient into a world-space one
    /// ([`crate::core::shade::normal_matrix_for_spacing`] for a spacing diagonal).
    /// Refused for MIP / minIP renderers (a projection shows one value per pixel).
    pub fn set_shading(&mut self, shading: Option<(Shading, NormalMatrix)>) -> Result<()> {
        let Some((s, n)) = shading else {
            self.shade = ShadePush::default();
            return Ok(());
        };
        if self.projection.is_some() {
            return Err(Error::Unsupported(
                "shading applies to composite blending only (MIP / minIP show one value per pixel)"
                    .into(),
            ));
        }
        s.validate()?;
        if n.iter().flatten().any(|x| !x.is_finite()) {
            return Err(Error::invalid("normal matrix", "entries must be finite"));
        }
        self.shade = ShadePush::new(&s, &n);
        Ok(())
    }

    /// The slices' push constants for `view`, or None while nothing can be sampled
    /// (the colormap or the descriptor sets are not recorded for upload yet).
    fn slice_push(&self, view: &DrawView) -> Result<Option<SlicePushConstants>> {
        let Some(cm) = &self.colormap else {
            return Err(Error::invalid("record_draw", "no colormap set"));
        };
        if cm.state != ImageState::FragmentShaderRead
            || self.bindings_dirty
            || !self.draw.bound(self.residency.atlases().len())
        {
            return Ok(None);
        }
        let shading = self.shade != ShadePush::default();
        if shading && self.residency.layout().margin < 1 && !self.residency.bricks().is_empty() {
            return Err(Error::invalid(
                "shading",
                "the bricks were packed without a ghost margin; shading needs PackOptions::margin = 1",
            ));
        }
        let (lo, hi) = cm.domain;
        let (scale, offset) = self
            .residency
            .volume()
            .map_or((1.0, 0.0), |v| v.texel_to_value());
        let spacing = self.draw.spacing();
        Ok(Some(SlicePushConstants {
            view_proj: view.view_proj.to_cols_array(),
            value_map: [scale, offset, lo, 1.0 / (hi - lo)],
            // w: channels of a stack (slice_channels.frag); slice.frag ignores it.
            colormap: [
                cm.entries as f32,
                spacing / cm.unit_distance,
                self.tau_scale(),
                if self.channels > 1 {
                    self.channels as f32
                } else {
                    0.0
                },
            ],
            shade: self.shade,
        }))
    }

    /// The frame slot the last `set_geometry` moved to (0 .. frames_in_flight).
    pub fn current_slot(&self) -> usize {
        self.draw.slot()
    }

    /// Upload copy time of chunks completed since the last call (polls first), and the
    /// draw time of the current slot's frame (waits for it).
    pub fn read_timings(&mut self, ctx: &Context) -> Result<GpuTimings> {
        self.read_slot_timings(ctx, self.draw.slot())
    }

    /// As [`Renderer::read_timings`], with the draw time of the frame recorded in
    /// `slot` (valid until `set_geometry` comes back to that slot; waits for it).
    pub fn read_slot_timings(&mut self, ctx: &Context, slot: usize) -> Result<GpuTimings> {
        if slot >= self.slot_stamped.len() {
            return Err(Error::invalid("frame slot", format!("{slot} out of range")));
        }
        self.poll(ctx)?;
        let mut t = GpuTimings::default();
        if self.upload_timed {
            t.upload_ms = Some(std::mem::take(&mut self.upload_gpu_ms));
            self.upload_timed = false;
        }
        if self.slot_stamped[slot] {
            t.draw_ms = Some(self.read_pair(ctx, self.slot_query(slot))?);
        }
        Ok(t)
    }

    /// The atlas images (for readback tests and tools), in layout order.
    pub fn atlases(&self) -> Vec<&Image> {
        self.residency.atlases().iter().map(|a| &a.image).collect()
    }

    /// Vertices of the current slot's geometry.
    pub fn vertex_count(&self) -> u64 {
        self.draw.vertex_count()
    }

    /// Destroys everything in reverse order of creation.
    ///
    /// # Safety
    /// The device has finished every submission that used the renderer (for example
    /// after `vkDeviceWaitIdle` or [`Renderer::wait_all`]).
    pub unsafe fn destroy(self, ctx: &Context) {
        self.release.destroy(ctx);
        if let Some(c) = self.colormap {
            c.image.destroy(ctx);
        }
        self.residency.destroy(ctx);
        if let Some(p) = self.projection {
            p.destroy(ctx);
        }
        // SAFETY: ours; null handles are no-ops.
        unsafe { ctx.device().destroy_query_pool(self.query_pool, None) };
        self.timeline.destroy(ctx);
        self.uploader.destroy(ctx);
        self.draw.destroy(ctx);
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
            ctx.instance()
                .get_physical_device_format_properties(ctx.physical_device(), f)
        };
        if p.optimal_tiling_features.contains(need) {
            return Ok(f);
        }
    }
    Err(Error::Unsupported(
        "no linearly filterable RGBA format for the colormap".into(),
    ))
}
