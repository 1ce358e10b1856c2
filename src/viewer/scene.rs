//! The only module that calls the renderer's embedding API (`sparsevol::gpu`): it wraps
//! the viewer's device in a host [`Context`], owns the [`Renderer`] and the scene's
//! colour target (the renderer's format, so a screenshot holds the same bytes as
//! `sparsevol render`), records uploads and slice draws into the frame's command buffer,
//! blits the scene into the swapchain image and reads screenshots back.
//!
//! A new brick set streams in while frames are drawn: the renderer repacks it against
//! what is resident (surviving bricks keep their place and texels), uploads a few staging
//! chunks per frame and says which bricks are complete; each frame slices only those
//! (the renderer's consistency rule: old survivors plus finished new bricks, never a
//! brick whose texels are not there). A set is *complete* once every brick is drawable.

use std::sync::Arc;

use ash::vk;
use gpu_allocator::MemoryLocation;

use crate::core::bricking::Prepared;
use crate::core::frame::{FrameScene, Slicing, slice_frame};
use crate::core::{Blend, Camera, PackOptions, TransferFunction, Volume};
use crate::gpu::buffer::{Buffer, BufferDesc};
use crate::gpu::image::{Image, ImageDesc};
use crate::gpu::{
    Context, DrawView, HostHandles, Renderer, RendererDesc, SubmitSignal, TargetFormat,
};

use super::error::{Result, ViewerError};
use super::host::Host;
use super::swapchain::color_range;

/// What placing a brick set did.
#[derive(Clone, Copy, Debug, Default)]
pub struct Applied {
    /// Bricks queued for upload (the rest kept their place and texels).
    pub bricks_queued: usize,
    pub bricks_kept: usize,
}

/// The scene's colour target and its readback buffer, sized like the window.
struct Target {
    image: Image,
    readback: Buffer,
    width: u32,
    height: u32,
}

/// Renderer, scene target and the brick set being drawn.
pub struct Scene {
    ctx: Context,
    renderer: Option<Renderer>,
    format: TargetFormat,
    target: Option<Target>,
    volume: Arc<Volume>,
    prepared: Option<Prepared>,
    /// The blend mode the renderer was built for (a switch rebuilds it).
    blend: Blend,
    frames_in_flight: u32,
    /// Bytes uploaded since the last [`Scene::take_uploaded`].
    uploaded: u64,
    /// Polygons of the last frame's geometry.
    pub polygons: u32,
}

impl Scene {
    /// Wraps `host`'s device and creates the renderer for `frames_in_flight` frames,
    /// drawing with `blend`.
    pub fn new(
        host: &Host,
        volume: Arc<Volume>,
        frames_in_flight: u32,
        blend: Blend,
    ) -> Result<Scene> {
        let allocator = host
            .allocator
            .clone()
            .ok_or_else(|| ViewerError::Unsupported("host has no allocator".into()))?;
        // SAFETY: the handles are the host's, made together for one device with the
        // features the renderer needs (see `Host::new`); the host outlives the scene
        // (`Scene::destroy` comes first at teardown) and submits only from this thread.
        let ctx = unsafe {
            Context::from_host(HostHandles {
                entry: host.entry.clone(),
                instance: host.instance.clone(),
                physical_device: host.physical_device,
                device: host.device.clone(),
                queue_family: host.queue_family,
                queue: host.queue,
                allocator,
                debug_utils: host.debug_utils,
            })
        }?;
        let format = TargetFormat::best(&ctx);
        let mut scene = Scene {
            ctx,
            renderer: None,
            format,
            target: None,
            volume,
            prepared: None,
            blend,
            frames_in_flight,
            uploaded: 0,
            polygons: 0,
        };
        match scene.create() {
            Ok(()) => Ok(scene),
            Err(e) => {
                scene.destroy();
                Err(e)
            }
        }
    }

    fn create(&mut self) -> Result<()> {
        let need = vk::FormatFeatureFlags::BLIT_SRC | vk::FormatFeatureFlags::TRANSFER_SRC;
        // SAFETY: plain query.
        let props = unsafe {
            self.ctx
                .instance()
                .get_physical_device_format_properties(self.ctx.physical_device(), self.format.vk())
        };
        if !props.optimal_tiling_features.contains(need) {
            return Err(ViewerError::Unsupported(format!(
                "{:?} cannot be blitted to the swapchain",
                self.format.vk()
            )));
        }
        let mut desc = RendererDesc::dynamic(self.format.vk());
        desc.frames_in_flight = self.frames_in_flight;
        desc.blend = self.blend;
        self.renderer = Some(Renderer::new(&self.ctx, &desc)?);
        Ok(())
    }

    /// The device's largest 3D image extent (the bricking's `max_extent`).
    pub fn max_extent(&self) -> u32 {
        self.ctx.properties().limits.max_image_dimension3_d
    }

    /// The brick set being drawn.
    pub fn prepared(&self) -> Option<&Prepared> {
        self.prepared.as_ref()
    }

    /// The blend mode being drawn.
    pub fn blend(&self) -> Blend {
        self.blend
    }

    /// Hands a new brick set and its colormap to the renderer, which repacks it
    /// against what is resident and streams the rest in over the next frames (see
    /// [`Scene::is_complete`]). Never waits for the device, except when `blend`
    /// differs from the mode being drawn: a renderer is built for one mode (a
    /// projection owns a value target and a resolve pipeline), so the scene waits for
    /// the device, destroys it and makes one for `blend`, which uploads every brick anew.
    pub fn apply(
        &mut self,
        prepared: Prepared,
        tf: &TransferFunction,
        pack: PackOptions,
        blend: Blend,
    ) -> Result<Applied> {
        if blend != self.blend {
            self.ctx.wait_idle()?;
            if let Some(r) = self.renderer.take() {
                // SAFETY: the device is idle; nothing recorded with it is pending.
                unsafe { r.destroy(&self.ctx) };
            }
            self.prepared = None;
            self.blend = blend;
            self.create()?;
        }
        let volume = self.volume.clone();
        let d0 = tf.unit_distance(volume.spacing());
        let ctx = &self.ctx;
        let r = self
            .renderer
            .as_mut()
            .ok_or_else(|| ViewerError::Unsupported("renderer not created".into()))?;
        let change = r.set_bricks(ctx, volume, &prepared.tree.bricks, pack)?;
        r.set_colormap(ctx, tf, d0)?;
        self.prepared = Some(prepared);
        Ok(Applied {
            bricks_queued: change.bricks_queued,
            bricks_kept: change.bricks_kept,
        })
    }

    /// The volume the next [`Scene::apply`] uploads from (a chunked source's snapshot
    /// holding the chunks its bricks read; the same samples wherever both hold them).
    pub fn set_volume(&mut self, volume: Arc<Volume>) {
        self.volume = volume;
    }

    /// Headlight shading on or off (default coefficients). The viewer packs with a
    /// ghost margin always, so this only changes a push constant. Shading lights the
    /// composite only: under MIP / minIP the checkbox is kept but has no effect.
    pub fn set_shading(&mut self, on: bool) -> Result<()> {
        let on = on && self.blend == Blend::Composite;
        let n = crate::core::shade::normal_from_affine(&self.volume.world_from_voxel());
        let r = self
            .renderer
            .as_mut()
            .ok_or_else(|| ViewerError::Unsupported("renderer not created".into()))?;
        r.set_shading(on.then(|| (crate::core::shade::Shading::default(), n)))?;
        Ok(())
    }

    /// True when every brick of the current set is on the device (drawable).
    pub fn is_complete(&self) -> bool {
        self.renderer.as_ref().is_some_and(|r| r.is_complete())
    }

    /// Bytes uploaded since the last call.
    pub fn take_uploaded(&mut self) -> u64 {
        std::mem::take(&mut self.uploaded)
    }

    /// (Re)creates the scene target for a `width × height` window. The device must
    /// be done with the old one.
    pub fn resize(&mut self, width: u32, height: u32) -> Result<()> {
        if let Some(t) = self.target.take() {
            t.image.destroy(&self.ctx);
            t.readback.destroy(&self.ctx);
        }
        let image = Image::create(
            &self.ctx,
            &ImageDesc {
                name: "viewer scene target",
                image_type: vk::ImageType::TYPE_2D,
                format: self.format.vk(),
                extent: vk::Extent3D {
                    width,
                    height,
                    depth: 1,
                },
                usage: vk::ImageUsageFlags::COLOR_ATTACHMENT | vk::ImageUsageFlags::TRANSFER_SRC,
            },
        )?;
        let texel = match self.format {
            TargetFormat::Rgba32F => 16,
            TargetFormat::Rgba16F => 8,
            TargetFormat::Rgba8 => 4,
        };
        let readback = match Buffer::create(
            &self.ctx,
            &BufferDesc {
                name: "viewer screenshot readback",
                size: width as u64 * height as u64 * texel,
                usage: vk::BufferUsageFlags::TRANSFER_DST,
                location: MemoryLocation::GpuToCpu,
            },
        ) {
            Ok(b) => b,
            Err(e) => {
                image.destroy(&self.ctx);
                return Err(e.into());
            }
        };
        self.target = Some(Target {
            image,
            readback,
            width,
            height,
        });
        Ok(())
    }

    /// Learns which copies completed, cuts this frame's slices for `cam` (`slices`
    /// through the volume's depth) from the bricks that are complete on the device, and
    /// hands them to the renderer (which waits for the frame that last used this
    /// vertex slot). True when the frame draws the whole current set.
    pub fn set_camera(&mut self, cam: &Camera, slices: u32) -> Result<bool> {
        let ctx = &self.ctx;
        let r = self
            .renderer
            .as_mut()
            .ok_or_else(|| ViewerError::Unsupported("renderer not created".into()))?;
        r.poll(ctx)?;
        let Some(p) = self.prepared.as_ref() else {
            return Ok(false);
        };
        let complete = r.is_complete();
        let scene = FrameScene {
            tree: &p.tree,
            layout: r.layout(),
            world_from_voxel: self.volume.world_from_voxel(),
            bounds: self.volume.world_bounds(),
            drawable: Some(r.drawable()),
        };
        let geo = slice_frame(&scene, cam, Slicing::Count(slices));
        self.polygons = geo.polygons;
        r.set_geometry(ctx, &geo)?;
        Ok(complete)
    }

    /// Records the scene into `cb`: pending uploads, the slices over `background` into
    /// the scene target, and a blit of it into `swap_image` (left in
    /// `TRANSFER_DST_OPTIMAL`); with `screenshot` also a copy into the readback buffer.
    /// Returns the renderer's timeline value, which the submission carrying `cb` must
    /// signal (or, if that submission fails, [`Scene::submit_failed`]).
    ///
    /// # Safety
    /// `cb` is a recording primary command buffer of the host's device, outside a
    /// pass, submitted on the host's queue after every earlier `record`'s; `swap_image`
    /// is an acquired swapchain image of `swap_extent` whose acquire semaphore the
    /// submission waits on at `ALL_TRANSFER`; [`Scene::set_camera`] came first.
    pub unsafe fn record(
        &mut self,
        cb: vk::CommandBuffer,
        view_proj: glam::Mat4,
        background: [f32; 3],
        swap_image: vk::Image,
        swap_extent: vk::Extent2D,
        screenshot: bool,
    ) -> Result<SubmitSignal> {
        let Some(t) = self.target.as_ref() else {
            return Err(ViewerError::Unsupported(
                "no scene target (window size 0?)".into(),
            ));
        };
        let (image, view, readback) = (t.image.raw, t.image.view, t.readback.raw);
        let extent = vk::Extent2D {
            width: t.width,
            height: t.height,
        };
        let has_set = self.prepared.is_some();
        let ctx = &self.ctx;
        let d = ctx.device();
        let r = self
            .renderer
            .as_mut()
            .ok_or_else(|| ViewerError::Unsupported("renderer not created".into()))?;
        // A few staging chunks per frame, as long as the ring has free ones.
        for _ in 0..r.stream().chunk_count.max(1) {
            if !r.has_pending_uploads() {
                break;
            }
            // SAFETY: outside a pass; submitted in order with the renderer's signal.
            let chunk = unsafe { r.record_uploads(ctx, cb) }?;
            self.uploaded += chunk.bytes;
            if chunk.ring_full || !chunk.more {
                break;
            }
        }
        if has_set && r.blend().is_projection() {
            // SAFETY: outside a pass, after the uploads, in the submission of the
            // record_draw below (which resolves the values); set_camera came first.
            unsafe {
                r.record_values(
                    ctx,
                    cb,
                    &DrawView {
                        view_proj,
                        area: full_area(extent),
                    },
                )
            }?;
        }
        // The previous frame's blit/copy read the target: wait for it, then discard.
        let to_attachment = vk::ImageMemoryBarrier2::default()
            .src_stage_mask(vk::PipelineStageFlags2::ALL_TRANSFER)
            .src_access_mask(vk::AccessFlags2::NONE)
            .dst_stage_mask(vk::PipelineStageFlags2::COLOR_ATTACHMENT_OUTPUT)
            .dst_access_mask(
                vk::AccessFlags2::COLOR_ATTACHMENT_WRITE | vk::AccessFlags2::COLOR_ATTACHMENT_READ,
            )
            .old_layout(vk::ImageLayout::UNDEFINED)
            .new_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
            .image(image)
            .subresource_range(color_range());
        // SAFETY: recording, outside a pass; our image.
        unsafe { barrier(d, cb, &[to_attachment], &[]) };
        let area = full_area(extent);
        let attachments = [vk::RenderingAttachmentInfo::default()
            .image_view(view)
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
        // SAFETY: dynamic rendering into our target in COLOR_ATTACHMENT_OPTIMAL.
        unsafe { d.cmd_begin_rendering(cb, &info) };
        let drawn = if has_set {
            // SAFETY: inside dynamic rendering of the renderer's target format;
            // uploads recorded above.
            unsafe { r.record_draw(ctx, cb, &DrawView { view_proj, area }) }
        } else {
            Ok(())
        };
        // SAFETY: matches the begin above.
        unsafe { d.cmd_end_rendering(cb) };
        drawn?;
        let target_to_src = vk::ImageMemoryBarrier2::default()
            .src_stage_mask(vk::PipelineStageFlags2::COLOR_ATTACHMENT_OUTPUT)
            .src_access_mask(vk::AccessFlags2::COLOR_ATTACHMENT_WRITE)
            .dst_stage_mask(vk::PipelineStageFlags2::BLIT | vk::PipelineStageFlags2::COPY)
            .dst_access_mask(vk::AccessFlags2::TRANSFER_READ)
            .old_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
            .new_layout(vk::ImageLayout::TRANSFER_SRC_OPTIMAL)
            .image(image)
            .subresource_range(color_range());
        let swap_to_dst = vk::ImageMemoryBarrier2::default()
            .src_stage_mask(vk::PipelineStageFlags2::ALL_TRANSFER)
            .src_access_mask(vk::AccessFlags2::NONE)
            .dst_stage_mask(vk::PipelineStageFlags2::BLIT)
            .dst_access_mask(vk::AccessFlags2::TRANSFER_WRITE)
            .old_layout(vk::ImageLayout::UNDEFINED)
            .new_layout(vk::ImageLayout::TRANSFER_DST_OPTIMAL)
            .image(swap_image)
            .subresource_range(color_range());
        // SAFETY: recording, outside a pass.
        unsafe { barrier(d, cb, &[target_to_src, swap_to_dst], &[]) };
        let layers = vk::ImageSubresourceLayers {
            aspect_mask: vk::ImageAspectFlags::COLOR,
            mip_level: 0,
            base_array_layer: 0,
            layer_count: 1,
        };
        let corner = |e: vk::Extent2D| vk::Offset3D {
            x: e.width as i32,
            y: e.height as i32,
            z: 1,
        };
        let region = vk::ImageBlit::default()
            .src_subresource(layers)
            .src_offsets([vk::Offset3D::default(), corner(extent)])
            .dst_subresource(layers)
            .dst_offsets([vk::Offset3D::default(), corner(swap_extent)]);
        // SAFETY: both images in the layouts set above.
        unsafe {
            d.cmd_blit_image(
                cb,
                image,
                vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                swap_image,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                &[region],
                vk::Filter::NEAREST,
            );
        }
        if screenshot {
            let copy = vk::BufferImageCopy::default()
                .image_subresource(layers)
                .image_extent(vk::Extent3D {
                    width: extent.width,
                    height: extent.height,
                    depth: 1,
                });
            let to_host = vk::BufferMemoryBarrier2::default()
                .src_stage_mask(vk::PipelineStageFlags2::COPY)
                .src_access_mask(vk::AccessFlags2::TRANSFER_WRITE)
                .dst_stage_mask(vk::PipelineStageFlags2::HOST)
                .dst_access_mask(vk::AccessFlags2::HOST_READ)
                .buffer(readback)
                .offset(0)
                .size(vk::WHOLE_SIZE);
            // SAFETY: the target is in TRANSFER_SRC_OPTIMAL; the buffer is ours and no
            // frame in flight copies into it (screenshots wait for their frame).
            unsafe {
                d.cmd_copy_image_to_buffer(
                    cb,
                    image,
                    vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                    readback,
                    &[copy],
                );
                barrier(d, cb, &[], &[to_host]);
            }
        }
        Ok(r.end_submission())
    }

    /// The submission that should have signalled `signal` failed: signal it on the host
    /// so nothing waits for it forever.
    pub fn submit_failed(&self, signal: SubmitSignal) {
        if let Some(r) = &self.renderer {
            r.signal_on_host(&self.ctx, signal.value);
        }
    }

    /// The screenshot copied by the last `record(.., screenshot = true)`, as RGBA8 the
    /// way `sparsevol render` converts its target. The frame must have finished.
    pub fn read_screenshot(&self) -> Result<image::RgbaImage> {
        let t = self
            .target
            .as_ref()
            .ok_or_else(|| ViewerError::Unsupported("no scene target".into()))?;
        let raw = t.readback.mapped()?;
        let to8 = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
        let bytes: Vec<u8> = match self.format {
            TargetFormat::Rgba8 => raw.to_vec(),
            TargetFormat::Rgba32F => raw
                .chunks_exact(4)
                .map(|f| to8(f32::from_le_bytes([f[0], f[1], f[2], f[3]])))
                .collect(),
            TargetFormat::Rgba16F => raw
                .chunks_exact(2)
                .map(|h| to8(half_to_f32(u16::from_le_bytes([h[0], h[1]]))))
                .collect(),
        };
        image::RgbaImage::from_raw(t.width, t.height, bytes)
            .ok_or_else(|| ViewerError::Unsupported("readback smaller than the image".into()))
    }

    /// Device memory in use by every allocation on the shared allocator, bytes.
    pub fn device_memory_bytes(&self) -> u64 {
        self.ctx.allocator().generate_report().total_allocated_bytes
    }

    /// Destroys target and renderer (waits for the device first). The host context
    /// destroys nothing of the host's.
    pub fn destroy(mut self) {
        let _ = self.ctx.wait_idle();
        if let Some(t) = self.target.take() {
            t.image.destroy(&self.ctx);
            t.readback.destroy(&self.ctx);
        }
        if let Some(r) = self.renderer.take() {
            // SAFETY: the device is idle.
            unsafe { r.destroy(&self.ctx) };
        }
        // SAFETY: a host context destroys nothing; everything made with it is gone.
        unsafe { self.ctx.destroy() };
    }
}

/// The whole of an `extent` large target.
fn full_area(extent: vk::Extent2D) -> vk::Rect2D {
    vk::Rect2D {
        offset: vk::Offset2D { x: 0, y: 0 },
        extent,
    }
}

/// One `vkCmdPipelineBarrier2` with the given image and buffer barriers.
///
/// # Safety
/// `cb` is recording on `device`, outside a render pass; the barriers name live objects.
unsafe fn barrier(
    device: &ash::Device,
    cb: vk::CommandBuffer,
    images: &[vk::ImageMemoryBarrier2<'_>],
    buffers: &[vk::BufferMemoryBarrier2<'_>],
) {
    let dep = vk::DependencyInfo::default()
        .image_memory_barriers(images)
        .buffer_memory_barriers(buffers);
    // SAFETY: the caller's contract.
    unsafe { device.cmd_pipeline_barrier2(cb, &dep) };
}

/// IEEE half to f32.
fn half_to_f32(h: u16) -> f32 {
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
