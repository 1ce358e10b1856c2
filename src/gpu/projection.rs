//! MIP / minIP on the slicing path (SPEC §12): the renderer's own one-channel float
//! *value target*, which the slices fill with blend op `MAX` (`MIN`), and the resolve
//! pass that maps it through the colormap into the host's target.
//!
//! What the renderer records for a projection (see [`super::Renderer::record_values`]
//! and [`super::Renderer::record_draw`]):
//! 1. outside the host's pass: barrier value target → colour attachment; dynamic
//!    rendering into it, cleared to −FLT_MAX (MIP) / +FLT_MAX (minIP); the slices;
//!    end; barrier value target → fragment-shader read;
//! 2. inside the host's pass: one full-screen triangle (scissored to the draw area)
//!    sampling the value target with `texelFetch` and the colormap, blended
//!    `ONE, ONE_MINUS_SRC_ALPHA` over what the host drew.
//!
//! The value target follows the draw area's extent; a new extent (or a new colormap
//! image) makes a new target and descriptor set, the old ones parked in the
//! [`DeferredRelease`] until the timeline passes the submissions that used them.

use ash::vk;

use super::barrier::{Barriers, ImageState, to_color_attachment, to_shader_read};
use super::context::Context;
use super::error::{Error, Result, VkResultExt};
use super::image::{Image, ImageDesc};
use super::pipeline::{PipelineKind, RenderTarget, ResolvePushConstants, SlicePipeline};
use super::release::{DeferredRelease, Garbage};
use crate::core::Blend;

/// Format of the value target.
pub const VALUE_FORMAT: vk::Format = vk::Format::R32_SFLOAT;

/// The blend op of the slices for `blend` (None for composite).
pub fn blend_op(blend: Blend) -> Option<vk::BlendOp> {
    match blend {
        Blend::Composite => None,
        Blend::Mip => Some(vk::BlendOp::MAX),
        Blend::Minip => Some(vk::BlendOp::MIN),
    }
}

/// Refuses a device that cannot blend into (or sample) a one-channel float target.
pub fn check_support(ctx: &Context) -> Result<()> {
    let need = vk::FormatFeatureFlags::COLOR_ATTACHMENT
        | vk::FormatFeatureFlags::COLOR_ATTACHMENT_BLEND
        | vk::FormatFeatureFlags::SAMPLED_IMAGE;
    // SAFETY: plain query on our physical device.
    let p = unsafe {
        ctx.instance()
            .get_physical_device_format_properties(ctx.physical_device(), VALUE_FORMAT)
    };
    if p.optimal_tiling_features.contains(need) {
        Ok(())
    } else {
        Err(Error::Unsupported(
            "MIP/minIP need a blendable, sampled R32_SFLOAT colour target".into(),
        ))
    }
}

/// The value target and the resolve pass of one renderer.
pub struct Projection {
    blend: Blend,
    resolve: SlicePipeline,
    sampler: vk::Sampler,
    target: Option<Image>,
    state: ImageState,
    pool: vk::DescriptorPool,
    set: vk::DescriptorSet,
    /// The colormap view the set was written with.
    colormap_view: vk::ImageView,
}

impl Projection {
    /// The resolve pipeline for the host's `target` and a sampler; a failure destroys
    /// what was made. Depth-tested targets are refused: a projection has no depth.
    pub fn new(ctx: &Context, target: &RenderTarget, blend: Blend) -> Result<Projection> {
        if !blend.is_projection() {
            return Err(Error::invalid("blend", "composite needs no value target"));
        }
        if target.has_depth() {
            return Err(Error::Unsupported(
                "MIP/minIP into a depth-tested target (a projection has no depth to test)".into(),
            ));
        }
        check_support(ctx)?;
        let resolve = SlicePipeline::create_kind(ctx, target, PipelineKind::Resolve)?;
        let info = vk::SamplerCreateInfo::default()
            .mag_filter(vk::Filter::NEAREST)
            .min_filter(vk::Filter::NEAREST)
            .mipmap_mode(vk::SamplerMipmapMode::NEAREST)
            .address_mode_u(vk::SamplerAddressMode::CLAMP_TO_EDGE)
            .address_mode_v(vk::SamplerAddressMode::CLAMP_TO_EDGE)
            .address_mode_w(vk::SamplerAddressMode::CLAMP_TO_EDGE)
            .max_lod(0.0);
        // SAFETY: valid device and create info.
        let sampler = match unsafe { ctx.device().create_sampler(&info, None) } {
            Ok(s) => s,
            Err(r) => {
                resolve.destroy(ctx);
                return Err(Error::from_vk("vkCreateSampler", r));
            }
        };
        ctx.name(sampler, "value target sampler");
        Ok(Projection {
            blend,
            resolve,
            sampler,
            target: None,
            state: ImageState::Undefined,
            pool: vk::DescriptorPool::null(),
            set: vk::DescriptorSet::null(),
            colormap_view: vk::ImageView::null(),
        })
    }

    /// MIP or minIP.
    pub fn blend(&self) -> Blend {
        self.blend
    }

    /// Device bytes of the value target (0 before the first frame).
    pub fn target_bytes(&self) -> u64 {
        self.target
            .as_ref()
            .map_or(0, |t| t.extent.width as u64 * t.extent.height as u64 * 4)
    }

    /// Makes the value target `extent` large and the resolve set point at it and at
    /// `colormap` (view) sampled with `colormap_sampler`; replaced objects are parked
    /// until `after`. New objects are made before old ones are parked, so a failure
    /// keeps the previous state.
    pub fn prepare(
        &mut self,
        ctx: &Context,
        release: &mut DeferredRelease,
        after: u64,
        extent: vk::Extent2D,
        colormap: vk::ImageView,
        colormap_sampler: vk::Sampler,
    ) -> Result<()> {
        let same_extent = self
            .target
            .as_ref()
            .is_some_and(|t| t.extent.width == extent.width && t.extent.height == extent.height);
        if same_extent && self.colormap_view == colormap {
            return Ok(());
        }
        let new_target = if same_extent {
            None
        } else {
            Some(Image::create(
                ctx,
                &ImageDesc {
                    name: "projection value target",
                    image_type: vk::ImageType::TYPE_2D,
                    format: VALUE_FORMAT,
                    extent: vk::Extent3D {
                        width: extent.width,
                        height: extent.height,
                        depth: 1,
                    },
                    usage: vk::ImageUsageFlags::COLOR_ATTACHMENT | vk::ImageUsageFlags::SAMPLED,
                },
            )?)
        };
        let view = match (&new_target, &self.target) {
            (Some(t), _) | (None, Some(t)) => t.view,
            (None, None) => unreachable!("a target exists or was just made"),
        };
        let (pool, set) = match self.write_set(ctx, view, colormap, colormap_sampler) {
            Ok(x) => x,
            Err(e) => {
                if let Some(t) = new_target {
                    t.destroy(ctx);
                }
                return Err(e);
            }
        };
        if let Some(t) = new_target {
            if let Some(old) = self.target.replace(t) {
                release.push(after, Garbage::Image(old));
            }
            self.state = ImageState::Undefined;
        }
        let old = std::mem::replace(&mut self.pool, pool);
        if old != vk::DescriptorPool::null() {
            release.push(after, Garbage::DescriptorPool(old));
        }
        self.set = set;
        self.colormap_view = colormap;
        Ok(())
    }

    fn write_set(
        &self,
        ctx: &Context,
        values: vk::ImageView,
        colormap: vk::ImageView,
        colormap_sampler: vk::Sampler,
    ) -> Result<(vk::DescriptorPool, vk::DescriptorSet)> {
        let sizes = [vk::DescriptorPoolSize::default()
            .ty(vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
            .descriptor_count(2)];
        let info = vk::DescriptorPoolCreateInfo::default()
            .max_sets(1)
            .pool_sizes(&sizes);
        // SAFETY: valid device and create info.
        let pool = unsafe { ctx.device().create_descriptor_pool(&info, None) }
            .vk("vkCreateDescriptorPool")?;
        ctx.name(pool, "resolve descriptors");
        let layouts = [self.resolve.set_layout];
        let info = vk::DescriptorSetAllocateInfo::default()
            .descriptor_pool(pool)
            .set_layouts(&layouts);
        // SAFETY: the pool has room for exactly this set.
        let set = match unsafe { ctx.device().allocate_descriptor_sets(&info) } {
            Ok(s) => s[0],
            Err(r) => {
                // SAFETY: just made, unused.
                unsafe { ctx.device().destroy_descriptor_pool(pool, None) };
                return Err(Error::from_vk("vkAllocateDescriptorSets", r));
            }
        };
        ctx.name(set, "resolve set");
        let values_info = [vk::DescriptorImageInfo::default()
            .sampler(self.sampler)
            .image_view(values)
            .image_layout(vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL)];
        let cm_info = [vk::DescriptorImageInfo::default()
            .sampler(colormap_sampler)
            .image_view(colormap)
            .image_layout(vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL)];
        let writes = [
            vk::WriteDescriptorSet::default()
                .dst_set(set)
                .dst_binding(0)
                .descriptor_type(vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
                .image_info(&values_info),
            vk::WriteDescriptorSet::default()
                .dst_set(set)
                .dst_binding(1)
                .descriptor_type(vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
                .image_info(&cm_info),
        ];
        // SAFETY: a fresh set no submission uses; views and samplers are alive.
        unsafe { ctx.device().update_descriptor_sets(&writes, &[]) };
        Ok((pool, set))
    }

    /// Begins dynamic rendering into the value target (after its barrier), cleared to
    /// the identity of the blend op. Returns false (and records nothing) before
    /// [`Projection::prepare`].
    ///
    /// # Safety
    /// `cb` is recording outside any render pass; [`Projection::end_values`] follows
    /// in the same command buffer.
    pub unsafe fn begin_values(&mut self, ctx: &Context, cb: vk::CommandBuffer) -> bool {
        let Some(t) = &self.target else {
            return false;
        };
        let clear = if self.blend == Blend::Mip {
            -f32::MAX
        } else {
            f32::MAX
        };
        let area = vk::Rect2D {
            offset: vk::Offset2D { x: 0, y: 0 },
            extent: vk::Extent2D {
                width: t.extent.width,
                height: t.extent.height,
            },
        };
        let attachments = [vk::RenderingAttachmentInfo::default()
            .image_view(t.view)
            .image_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
            .load_op(vk::AttachmentLoadOp::CLEAR)
            .store_op(vk::AttachmentStoreOp::STORE)
            .clear_value(vk::ClearValue {
                color: vk::ClearColorValue {
                    float32: [clear, 0.0, 0.0, 0.0],
                },
            })];
        let info = vk::RenderingInfo::default()
            .render_area(area)
            .layer_count(1)
            .color_attachments(&attachments);
        // SAFETY: the caller's contract; the target is ours. Its previous content is
        // not needed (cleared), but the transition still orders after earlier reads.
        unsafe {
            Barriers::new()
                .image(to_color_attachment(t.raw, self.state))
                .record(ctx.device(), cb);
            ctx.device().cmd_begin_rendering(cb, &info);
        }
        self.state = ImageState::ColorAttachment;
        true
    }

    /// The value target's extent as a draw area at the origin.
    pub fn values_area(&self) -> Option<vk::Rect2D> {
        self.target.as_ref().map(|t| vk::Rect2D {
            offset: vk::Offset2D { x: 0, y: 0 },
            extent: vk::Extent2D {
                width: t.extent.width,
                height: t.extent.height,
            },
        })
    }

    /// Ends the value rendering and makes the values readable by the resolve.
    ///
    /// # Safety
    /// Follows a [`Projection::begin_values`] that returned true, in the same `cb`.
    pub unsafe fn end_values(&mut self, ctx: &Context, cb: vk::CommandBuffer) {
        let Some(t) = &self.target else {
            return;
        };
        // SAFETY: the caller's contract.
        unsafe {
            ctx.device().cmd_end_rendering(cb);
            Barriers::new()
                .image(to_shader_read(t.raw, self.state))
                .record(ctx.device(), cb);
        }
        self.state = ImageState::FragmentShaderRead;
    }

    /// True when the values of a frame are ready for [`Projection::record_resolve`].
    pub fn ready(&self) -> bool {
        self.state == ImageState::FragmentShaderRead && self.set != vk::DescriptorSet::null()
    }

    /// Records the resolve triangle into the host's pass over `area`.
    ///
    /// # Safety
    /// `cb` is recording inside the host's pass compatible with the resolve pipeline's
    /// target; [`Projection::ready`] is true, and the colormap is in
    /// `SHADER_READ_ONLY_OPTIMAL` when `cb` executes.
    pub unsafe fn record_resolve(
        &self,
        ctx: &Context,
        cb: vk::CommandBuffer,
        area: vk::Rect2D,
        push: &ResolvePushConstants,
    ) {
        let d = ctx.device();
        // SAFETY: the caller's contract; every handle is ours and alive.
        unsafe {
            d.cmd_set_viewport(
                cb,
                0,
                &[vk::Viewport {
                    x: area.offset.x as f32,
                    y: area.offset.y as f32,
                    width: area.extent.width as f32,
                    height: area.extent.height as f32,
                    min_depth: 0.0,
                    max_depth: 1.0,
                }],
            );
            d.cmd_set_scissor(cb, 0, &[area]);
            d.cmd_bind_pipeline(cb, vk::PipelineBindPoint::GRAPHICS, self.resolve.raw);
            d.cmd_push_constants(
                cb,
                self.resolve.layout,
                vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT,
                0,
                bytemuck::bytes_of(push),
            );
            d.cmd_bind_descriptor_sets(
                cb,
                vk::PipelineBindPoint::GRAPHICS,
                self.resolve.layout,
                0,
                &[self.set],
                &[],
            );
            d.cmd_draw(cb, 3, 1, 0, 0);
        }
    }

    /// Destroys pool, target, sampler and pipeline, in reverse order of creation. The
    /// GPU must be done with them.
    pub fn destroy(self, ctx: &Context) {
        // SAFETY: ours; null handles are no-ops.
        unsafe { ctx.device().destroy_descriptor_pool(self.pool, None) };
        if let Some(t) = self.target {
            t.destroy(ctx);
        }
        // SAFETY: ours.
        unsafe { ctx.device().destroy_sampler(self.sampler, None) };
        self.resolve.destroy(ctx);
    }
}
