//! The first host of the renderer: an offscreen target (RGBA32F — the default —
//! RGBA16F or RGBA8), a ring of command buffers submitted with `vkQueueSubmit2` and
//! tagged with the renderer's timeline, readback to an RGBA8 `image::RgbaImage`.
//! Uploads stream: one staging chunk per submission, the CPU gathering the next chunk
//! while the device copies the previous one. PNG files and one-shot stills live in
//! [`crate::headless`].

use std::sync::Arc;
use std::time::Instant;

use ash::vk;
use gpu_allocator::MemoryLocation;

use super::atlas::LayoutChange;
use super::barrier::{Barriers, ImageState, to_color_attachment, to_shader_read, to_transfer_src};
use super::buffer::{Buffer, BufferDesc};
use super::context::Context;
use super::error::{Error, Result, VkResultExt};
use super::image::{COLOR_LAYERS, Image, ImageDesc};
use super::renderer::{DrawView, Renderer, RendererDesc};
use super::stream::StreamDesc;
use crate::core::{
    AtlasLayout, Blend, Brick, PackOptions, SliceGeometry, TransferFunction, Volume,
};

/// The colour format blending accumulates in. Read back, both become RGBA8.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum TargetFormat {
    /// `R32G32B32A32_SFLOAT`: the most exact; blending it is optional in Vulkan
    /// (lavapipe and desktop GPUs have it). The default.
    #[default]
    Rgba32F,
    /// `R16G16B16A16_SFLOAT`: hundreds of faint slices add up instead of rounding
    /// away at 8 bits per blend; blendable everywhere.
    Rgba16F,
    /// `R8G8B8A8_UNORM`: what a typical swapchain blends in.
    Rgba8,
}

impl TargetFormat {
    /// The Vulkan format.
    pub fn vk(self) -> vk::Format {
        match self {
            TargetFormat::Rgba32F => vk::Format::R32G32B32A32_SFLOAT,
            TargetFormat::Rgba16F => vk::Format::R16G16B16A16_SFLOAT,
            TargetFormat::Rgba8 => vk::Format::R8G8B8A8_UNORM,
        }
    }

    /// The most exact format the device can blend into: RGBA32F, else RGBA16F.
    pub fn best(ctx: &Context) -> TargetFormat {
        let need = vk::FormatFeatureFlags::COLOR_ATTACHMENT
            | vk::FormatFeatureFlags::COLOR_ATTACHMENT_BLEND
            | vk::FormatFeatureFlags::TRANSFER_SRC;
        // SAFETY: plain query on our physical device.
        let p = unsafe {
            ctx.instance().get_physical_device_format_properties(
                ctx.physical_device(),
                vk::Format::R32G32B32A32_SFLOAT,
            )
        };
        if p.optimal_tiling_features.contains(need) {
            TargetFormat::Rgba32F
        } else {
            TargetFormat::Rgba16F
        }
    }

    fn texel_bytes(self) -> u64 {
        match self {
            TargetFormat::Rgba32F => 16,
            TargetFormat::Rgba16F => 8,
            TargetFormat::Rgba8 => 4,
        }
    }
}

/// How to build an [`Offscreen`].
#[derive(Clone, Copy, Debug)]
pub struct OffscreenDesc {
    pub width: u32,
    pub height: u32,
    pub format: TargetFormat,
    /// Staging ring knobs for uploads.
    pub stream: StreamDesc,
    /// Composite or a projection (MIP / minIP).
    pub blend: Blend,
}

impl OffscreenDesc {
    /// `width × height`, RGBA32F, default staging ring (see [`TargetFormat::best`]).
    pub fn new(width: u32, height: u32) -> Self {
        OffscreenDesc {
            width,
            height,
            format: TargetFormat::default(),
            stream: StreamDesc::default(),
            blend: Blend::Composite,
        }
    }
}

/// IEEE half to f32 (readback of RGBA16F targets).
fn f16_to_f32(h: u16) -> f32 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = ((h >> 10) & 0x1f) as i32;
    let mant = (h & 0x3ff) as f32;
    sign * match exp {
        0 => mant * 2f32.powi(-24),
        31 if mant == 0.0 => f32::INFINITY,
        31 => f32::NAN,
        e => (1.0 + mant / 1024.0) * 2f32.powi(e - 15),
    }
}

/// What an upload moved and how fast.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct UploadReport {
    /// Bytes copied (bricks and colormap).
    pub bytes: u64,
    /// Copy regions.
    pub regions: u32,
    /// Staging chunks (submissions).
    pub chunks: u32,
    /// Sum of the GPU copy times (timestamps), ms.
    pub gpu_ms: f64,
    /// CPU time gathering texels into staging, ms.
    pub gather_ms: f64,
    /// Times the CPU found every chunk in flight and waited for the oldest.
    pub ring_waits: u32,
    /// Wall time of the whole upload: gathers, submits and the final wait, ms.
    pub wall_ms: f64,
    /// Most staging bytes allocated at once during the upload (chunks are sized to the
    /// pending bytes and released once the upload finished).
    pub staging_peak_bytes: u64,
}

impl UploadReport {
    /// Throughput in MB/s (10^6 bytes) over the wall time.
    pub fn wall_mb_per_s(&self) -> f64 {
        mb_per_s(self.bytes, self.wall_ms)
    }

    /// Throughput in MB/s over the GPU copy time.
    pub fn gpu_mb_per_s(&self) -> f64 {
        mb_per_s(self.bytes, self.gpu_ms)
    }

    /// Gather throughput in MB/s (CPU time writing texels into staging).
    pub fn gather_mb_per_s(&self) -> f64 {
        mb_per_s(self.bytes, self.gather_ms)
    }
}

fn mb_per_s(bytes: u64, ms: f64) -> f64 {
    if ms > 0.0 {
        bytes as f64 / 1e6 / (ms * 1e-3)
    } else {
        0.0
    }
}

/// Times of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct FrameReport {
    /// GPU time of the draws (timestamps), ms.
    pub draw_gpu_ms: f64,
    /// Bytes uploaded to draw this frame (0 while the view moves: the opacity
    /// correction is a push constant).
    pub upload_bytes: u64,
    /// Wall time: vertex upload (set_geometry), record, submit and wait, ms.
    pub wall_ms: f64,
}

/// One command buffer of the ring and the timeline value its last submission signals.
struct Commands {
    cb: vk::CommandBuffer,
    tag: u64,
}

/// Offscreen target, command buffer ring and renderer.
pub struct Offscreen {
    renderer: Renderer,
    target: Image,
    target_state: ImageState,
    readback: Buffer,
    pool: vk::CommandPool,
    ring: Vec<Commands>,
    next: usize,
    width: u32,
    height: u32,
    format: TargetFormat,
}

/// Checks an image size against the device.
pub fn check_size(ctx: &Context, width: u32, height: u32) -> Result<()> {
    let max = ctx.properties().limits.max_image_dimension2_d;
    if width == 0 || height == 0 || width > max || height > max {
        return Err(Error::invalid(
            "image size",
            format!("{width}x{height}; each side must be 1 ..= {max}"),
        ));
    }
    Ok(())
}

impl Offscreen {
    /// A `width × height` target in the most exact blendable format
    /// ([`TargetFormat::best`]) with a renderer for it.
    pub fn new(ctx: &Context, width: u32, height: u32) -> Result<Offscreen> {
        Self::with_blend(ctx, width, height, Blend::Composite)
    }

    /// As [`Offscreen::new`], drawing with `blend`.
    pub fn with_blend(ctx: &Context, width: u32, height: u32, blend: Blend) -> Result<Offscreen> {
        let mut desc = OffscreenDesc::new(width, height);
        desc.format = TargetFormat::best(ctx);
        desc.blend = blend;
        Self::with_desc(ctx, &desc)
    }

    /// A target as described. A format the device cannot blend into is
    /// [`Error::Unsupported`].
    pub fn with_desc(ctx: &Context, od: &OffscreenDesc) -> Result<Offscreen> {
        let need = vk::FormatFeatureFlags::COLOR_ATTACHMENT
            | vk::FormatFeatureFlags::COLOR_ATTACHMENT_BLEND
            | vk::FormatFeatureFlags::TRANSFER_SRC;
        // SAFETY: plain query on our physical device.
        let p = unsafe {
            ctx.instance()
                .get_physical_device_format_properties(ctx.physical_device(), od.format.vk())
        };
        if !p.optimal_tiling_features.contains(need) {
            return Err(Error::Unsupported(format!(
                "blending into {:?} offscreen targets",
                od.format.vk()
            )));
        }
        let (width, height) = (od.width, od.height);
        check_size(ctx, width, height)?;
        let mut desc = RendererDesc::dynamic(od.format.vk());
        desc.stream = od.stream;
        desc.blend = od.blend;
        let renderer = Renderer::new(ctx, &desc)?;
        let target = match Image::create(
            ctx,
            &ImageDesc {
                name: "offscreen target",
                image_type: vk::ImageType::TYPE_2D,
                format: od.format.vk(),
                extent: vk::Extent3D {
                    width,
                    height,
                    depth: 1,
                },
                usage: vk::ImageUsageFlags::COLOR_ATTACHMENT | vk::ImageUsageFlags::TRANSFER_SRC,
            },
        ) {
            Ok(t) => t,
            Err(e) => {
                // SAFETY: nothing was submitted.
                unsafe { renderer.destroy(ctx) };
                return Err(e);
            }
        };
        let readback = match Buffer::create(
            ctx,
            &BufferDesc {
                name: "offscreen readback",
                size: width as u64 * height as u64 * od.format.texel_bytes(),
                usage: vk::BufferUsageFlags::TRANSFER_DST,
                location: MemoryLocation::GpuToCpu,
            },
        ) {
            Ok(b) => b,
            Err(e) => {
                target.destroy(ctx);
                // SAFETY: nothing was submitted.
                unsafe { renderer.destroy(ctx) };
                return Err(e);
            }
        };
        let mut o = Offscreen {
            renderer,
            target,
            target_state: ImageState::Undefined,
            readback,
            pool: vk::CommandPool::null(),
            ring: Vec::new(),
            next: 0,
            width,
            height,
            format: od.format,
        };
        let cbs = od.stream.chunk_count.max(1) + 1;
        match o.create_commands(ctx, cbs) {
            Ok(()) => Ok(o),
            Err(e) => {
                o.destroy(ctx);
                Err(e)
            }
        }
    }

    fn create_commands(&mut self, ctx: &Context, count: u32) -> Result<()> {
        let info = vk::CommandPoolCreateInfo::default()
            .queue_family_index(ctx.queue_family())
            .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
        // SAFETY: valid device and create info.
        self.pool =
            unsafe { ctx.device().create_command_pool(&info, None) }.vk("vkCreateCommandPool")?;
        ctx.name(self.pool, "offscreen command pool");
        let info = vk::CommandBufferAllocateInfo::default()
            .command_pool(self.pool)
            .level(vk::CommandBufferLevel::PRIMARY)
            .command_buffer_count(count);
        // SAFETY: the pool is ours.
        let cbs = unsafe { ctx.device().allocate_command_buffers(&info) }
            .vk("vkAllocateCommandBuffers")?;
        for (i, cb) in cbs.into_iter().enumerate() {
            ctx.name(cb, &format!("offscreen commands {i}"));
            self.ring.push(Commands { cb, tag: 0 });
        }
        Ok(())
    }

    /// Target width and height.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The renderer.
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// The renderer, to change bricks or colormap between frames.
    pub fn renderer_mut(&mut self) -> &mut Renderer {
        &mut self.renderer
    }

    /// Records with `f` into the next command buffer of the ring (waiting until its
    /// previous submission completed) and submits it, signalling the renderer's
    /// timeline; with `wait` also waits for it. Returns `f`'s value.
    fn submit<T>(
        &mut self,
        ctx: &Context,
        wait: bool,
        f: impl FnOnce(&mut Self, vk::CommandBuffer) -> Result<T>,
    ) -> Result<T> {
        let i = self.next;
        self.next = (i + 1) % self.ring.len();
        self.renderer.wait_for(ctx, self.ring[i].tag)?;
        let cb = self.ring[i].cb;
        let d = &ctx.device();
        // SAFETY: the command buffer is ours and its last submission completed.
        unsafe {
            d.reset_command_buffer(cb, vk::CommandBufferResetFlags::empty())
                .vk("vkResetCommandBuffer")?;
            d.begin_command_buffer(
                cb,
                &vk::CommandBufferBeginInfo::default()
                    .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT),
            )
            .vk("vkBeginCommandBuffer")?;
        }
        let recorded = f(self, cb);
        // SAFETY: recording state; ended even when `f` failed so the buffer can reset.
        let ended = unsafe { ctx.device().end_command_buffer(cb) }.vk("vkEndCommandBuffer");
        // The renderer's value is handed out (and must be signalled) only for a
        // submission that happens; a failed recording is never submitted.
        let value = recorded?;
        ended?;
        let signal = self.renderer.end_submission();
        let cbs = [vk::CommandBufferSubmitInfo::default().command_buffer(cb)];
        let signals = [signal.submit_info()];
        let submit = vk::SubmitInfo2::default()
            .command_buffer_infos(&cbs)
            .signal_semaphore_infos(&signals);
        // SAFETY: the buffer is fully recorded; the timeline value is new.
        let submitted = unsafe {
            ctx.device()
                .queue_submit2(ctx.queue(), &[submit], vk::Fence::null())
        }
        .vk("vkQueueSubmit2");
        if let Err(e) = submitted {
            // Nobody will signal `signal.value`: do it on the host so waits end.
            self.renderer.signal_on_host(ctx, signal.value);
            return Err(e);
        }
        self.ring[i].tag = signal.value;
        if wait {
            self.renderer.wait_for(ctx, signal.value)?;
        }
        Ok(value)
    }

    /// [`Offscreen::load`] for a stack of channels ([`Renderer::set_channels`]), one
    /// colormap per channel over a common domain ([`Renderer::set_channel_colormaps`]).
    pub fn load_channels(
        &mut self,
        ctx: &Context,
        volumes: &[Arc<Volume>],
        tfs: &[&TransferFunction],
        bricks: &[Brick],
        layout: &AtlasLayout,
    ) -> Result<(LayoutChange, UploadReport)> {
        let (Some(v), Some(tf)) = (volumes.first(), tfs.first()) else {
            return Err(Error::invalid("channels", "no volume or colormap given"));
        };
        let d0 = tf.unit_distance(v.spacing());
        let change = self.renderer.set_channels(ctx, volumes, bricks, layout)?;
        self.renderer.set_channel_colormaps(ctx, tfs, d0)?;
        let report = self.upload(ctx)?;
        Ok((change, report))
    }

    /// Sets volume, bricks, layout and colormap, and uploads them (streamed).
    pub fn load(
        &mut self,
        ctx: &Context,
        volume: Arc<Volume>,
        tf: &TransferFunction,
        bricks: &[Brick],
        layout: &AtlasLayout,
    ) -> Result<(LayoutChange, UploadReport)> {
        let d0 = tf.unit_distance(volume.spacing());
        let change = self.renderer.set_volume(ctx, volume, bricks, layout)?;
        self.renderer.set_colormap(ctx, tf, d0)?;
        let report = self.upload(ctx)?;
        Ok((change, report))
    }

    /// The colormap-change path: the renderer repacks `bricks` against what is
    /// resident ([`Renderer::set_bricks`]), takes the new colormap, and uploads what is
    /// missing. The layout to slice with is [`Renderer::layout`].
    pub fn change(
        &mut self,
        ctx: &Context,
        volume: Arc<Volume>,
        tf: &TransferFunction,
        bricks: &[Brick],
        opts: PackOptions,
    ) -> Result<(LayoutChange, UploadReport)> {
        let d0 = tf.unit_distance(volume.spacing());
        let change = self.renderer.set_bricks(ctx, volume, bricks, opts)?;
        self.renderer.set_colormap(ctx, tf, d0)?;
        let report = self.upload(ctx)?;
        Ok((change, report))
    }

    /// Records and submits one staging chunk without waiting for it (a step of a
    /// streaming upload; frames may be drawn in between). Returns the chunk's stats.
    pub fn upload_step(&mut self, ctx: &Context) -> Result<super::stream::ChunkStats> {
        self.renderer.poll(ctx)?;
        if !self.renderer.has_pending_uploads() {
            return Ok(Default::default());
        }
        let stats = self.submit(ctx, false, |s, cb| {
            // SAFETY: outside a pass; submitted in order with the renderer's signal.
            unsafe { s.renderer.record_uploads(ctx, cb) }
        })?;
        if stats.ring_full {
            self.renderer.wait_for_staging(ctx)?;
        }
        Ok(stats)
    }

    /// Uploads whatever is pending, one staging chunk per submission, without waiting
    /// between chunks unless the ring is full; then waits for the last one.
    pub fn upload(&mut self, ctx: &Context) -> Result<UploadReport> {
        let t0 = Instant::now();
        self.renderer.read_timings(ctx)?; // drop earlier copy times
        let mut report = UploadReport::default();
        loop {
            let chunk = self.submit(ctx, false, |s, cb| {
                // SAFETY: outside a pass; submitted in order with the renderer's signal.
                unsafe { s.renderer.record_uploads(ctx, cb) }
            })?;
            report.bytes += chunk.bytes;
            report.regions += chunk.regions;
            report.gather_ms += chunk.gather_ms;
            report.staging_peak_bytes = report.staging_peak_bytes.max(chunk.staging_bytes);
            if chunk.ring_full {
                report.ring_waits += 1;
                self.renderer.wait_for_staging(ctx)?;
            } else {
                report.chunks += 1;
            }
            if !chunk.more {
                break;
            }
        }
        self.renderer.wait_all(ctx)?;
        report.wall_ms = t0.elapsed().as_secs_f64() * 1e3;
        report.gpu_ms = self.renderer.read_timings(ctx)?.upload_ms.unwrap_or(0.0);
        Ok(report)
    }

    /// Draws `geometry` seen through `view_proj` over an opaque `background` (RGB in
    /// 0..1) and waits for the GPU. Pending uploads are completed first, so the frame
    /// shows every brick. The image stays on the GPU until [`Offscreen::read_image`].
    pub fn draw(
        &mut self,
        ctx: &Context,
        geometry: &SliceGeometry,
        view_proj: glam::Mat4,
        background: [f32; 3],
    ) -> Result<FrameReport> {
        let t0 = Instant::now();
        let mut uploaded = 0;
        if self.renderer.has_pending_uploads() || !self.renderer.is_complete() {
            uploaded = self.upload(ctx)?.bytes;
        }
        let mut report = self.draw_now(ctx, geometry, view_proj, background)?;
        report.wall_ms = t0.elapsed().as_secs_f64() * 1e3;
        report.upload_bytes = uploaded;
        Ok(report)
    }

    /// Draws `geometry` without completing pending uploads (a frame while streaming:
    /// slice only the bricks [`Renderer::drawable`] reports) and waits for the GPU.
    pub fn draw_now(
        &mut self,
        ctx: &Context,
        geometry: &SliceGeometry,
        view_proj: glam::Mat4,
        background: [f32; 3],
    ) -> Result<FrameReport> {
        let t0 = Instant::now();
        self.renderer.poll(ctx)?;
        self.renderer.set_geometry(ctx, geometry)?;
        let area = vk::Rect2D {
            offset: vk::Offset2D { x: 0, y: 0 },
            extent: vk::Extent2D {
                width: self.width,
                height: self.height,
            },
        };
        let view = DrawView { view_proj, area };
        self.submit(ctx, true, |s, cb| {
            if s.renderer.blend().is_projection() {
                // SAFETY: recording, outside a pass; the resolve follows below in the
                // same submission.
                unsafe { s.renderer.record_values(ctx, cb, &view)? };
            }
            let from = s.target_state;
            // SAFETY: recording, outside a pass; the target is ours.
            unsafe {
                Barriers::new()
                    .image(to_color_attachment(s.target.raw, from))
                    .record(ctx.device(), cb)
            };
            s.target_state = ImageState::ColorAttachment;
            let attachments = [vk::RenderingAttachmentInfo::default()
                .image_view(s.target.view)
                .image_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
                .load_op(vk::AttachmentLoadOp::CLEAR)
                .store_op(vk::AttachmentStoreOp::STORE)
                .clear_value(vk::ClearValue {
                    color: vk::ClearColorValue {
                        float32: [background[0], background[1], background[2], 1.0],
                    },
                })];
            let info = vk::RenderingInfo::default()
                .render_area(area)
                .layer_count(1)
                .color_attachments(&attachments);
            // SAFETY: dynamic rendering into our target, in COLOR_ATTACHMENT_OPTIMAL.
            unsafe { ctx.device().cmd_begin_rendering(cb, &info) };
            // SAFETY: inside dynamic rendering compatible with the pipeline's format.
            let drawn = unsafe { s.renderer.record_draw(ctx, cb, &view) };
            // SAFETY: matches the begin above; ended even when the draw failed.
            unsafe { ctx.device().cmd_end_rendering(cb) };
            drawn
        })?;
        let t = self.renderer.read_timings(ctx)?;
        Ok(FrameReport {
            draw_gpu_ms: t.draw_ms.unwrap_or(0.0),
            upload_bytes: 0,
            wall_ms: t0.elapsed().as_secs_f64() * 1e3,
        })
    }

    /// Copies the target back and returns it as RGBA8 (row 0 is the top row).
    pub fn read_image(&mut self, ctx: &Context) -> Result<image::RgbaImage> {
        if self.target_state == ImageState::Undefined {
            return Err(Error::invalid("read_image", "nothing drawn yet"));
        }
        self.submit(ctx, true, |s, cb| {
            let region = vk::BufferImageCopy::default()
                .image_subresource(COLOR_LAYERS)
                .image_extent(s.target.extent);
            // SAFETY: outside a pass; target and readback buffer are ours.
            unsafe {
                Barriers::new()
                    .image(to_transfer_src(s.target.raw, s.target_state))
                    .record(ctx.device(), cb);
                ctx.device().cmd_copy_image_to_buffer(
                    cb,
                    s.target.raw,
                    vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                    s.readback.raw,
                    &[region],
                );
                Barriers::new().transfer_to_host().record(ctx.device(), cb);
            }
            s.target_state = ImageState::TransferSrc;
            Ok(())
        })?;
        let raw = self.readback.mapped()?;
        let bytes = match self.format {
            TargetFormat::Rgba8 => raw.to_vec(),
            TargetFormat::Rgba32F => raw
                .chunks_exact(4)
                .map(|f| {
                    let x = f32::from_le_bytes([f[0], f[1], f[2], f[3]]);
                    (x.clamp(0.0, 1.0) * 255.0).round() as u8
                })
                .collect(),
            TargetFormat::Rgba16F => raw
                .chunks_exact(2)
                .map(|h| {
                    let x = f16_to_f32(u16::from_le_bytes([h[0], h[1]]));
                    (x.clamp(0.0, 1.0) * 255.0).round() as u8
                })
                .collect(),
        };
        image::RgbaImage::from_raw(self.width, self.height, bytes)
            .ok_or_else(|| Error::invalid("readback", "buffer smaller than the image"))
    }

    /// Copies atlas `index` back (texels, x fastest, as uploaded). For tests and tools.
    pub fn read_atlas(&mut self, ctx: &Context, index: usize) -> Result<Vec<u8>> {
        if self.renderer.has_pending_uploads() {
            return Err(Error::invalid("read_atlas", "uploads are still pending"));
        }
        self.renderer.wait_all(ctx)?;
        let atlases = self.renderer.atlases();
        let atlas = atlases
            .get(index)
            .ok_or_else(|| Error::invalid("read_atlas", format!("no atlas {index}")))?;
        let (raw, extent) = (atlas.raw, atlas.extent);
        let texel = match atlas.format {
            vk::Format::R8_UNORM => 1,
            _ => 2,
        };
        let size = extent.width as u64 * extent.height as u64 * extent.depth as u64 * texel;
        let mut buffer = Buffer::create(
            ctx,
            &BufferDesc {
                name: "atlas readback",
                size,
                usage: vk::BufferUsageFlags::TRANSFER_DST,
                location: MemoryLocation::GpuToCpu,
            },
        )?;
        let dst = buffer.raw;
        let result = self.submit(ctx, true, |_, cb| {
            let region = vk::BufferImageCopy::default()
                .image_subresource(COLOR_LAYERS)
                .image_extent(extent);
            let from = ImageState::FragmentShaderRead;
            // SAFETY: outside a pass; the atlas was left in shader-read by the uploads.
            unsafe {
                Barriers::new()
                    .image(to_transfer_src(raw, from))
                    .record(ctx.device(), cb);
                ctx.device().cmd_copy_image_to_buffer(
                    cb,
                    raw,
                    vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                    dst,
                    &[region],
                );
                Barriers::new()
                    .image(to_shader_read(raw, ImageState::TransferSrc))
                    .transfer_to_host()
                    .record(ctx.device(), cb);
            }
            Ok(())
        });
        let bytes = result.and_then(|()| Ok(buffer.mapped_mut()?.to_vec()));
        buffer.destroy(ctx);
        bytes
    }

    /// Device bytes of the target and its readback buffer.
    pub fn target_bytes(&self) -> u64 {
        self.width as u64 * self.height as u64 * self.format.texel_bytes() * 2
    }

    /// Destroys command pool, readback buffer, target and renderer. Waits for the GPU
    /// first.
    pub fn destroy(self, ctx: &Context) {
        if let Err(e) = ctx.wait_idle() {
            ctx.validation_log()
                .push(format!("[offscreen] destroy: {e}"));
        }
        // SAFETY: ours, and the device is idle; null handles are no-ops (the pool frees
        // its command buffers).
        unsafe { ctx.device().destroy_command_pool(self.pool, None) };
        self.readback.destroy(ctx);
        self.target.destroy(ctx);
        // SAFETY: the device is idle.
        unsafe { self.renderer.destroy(ctx) };
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn half_floats() {
        assert_eq!(super::f16_to_f32(0x3c00), 1.0);
        assert_eq!(super::f16_to_f32(0x3800), 0.5);
        assert_eq!(super::f16_to_f32(0x0000), 0.0);
        assert_eq!(super::f16_to_f32(0xc000), -2.0);
        assert!((super::f16_to_f32(0x0001) - 5.96e-8).abs() < 1e-9);
    }
}
