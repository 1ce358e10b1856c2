//! The slice pipeline: vertex input [`SliceVertex`], push-constant view-projection,
//! value mapping and opacity correction, atlas + colormap samplers in set 0, blending
//! `ONE, ONE_MINUS_SRC_ALPHA`, viewport and scissor dynamic. With a depth attachment the
//! slices are depth-tested read-only (`LESS_OR_EQUAL`, no writes) against the host's
//! depth, so opaque host geometry occludes the volume. Built for dynamic rendering
//! (Vulkan 1.3) or against a host's render pass.

use std::io::Cursor;

use ash::vk;

use super::context::Context;
use super::error::{Error, Result, VkResultExt};
use crate::core::SliceVertex;
use crate::core::shade::{NormalMatrix, Shading};

static SLICE_VERT: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/slice.vert.spv"));
static SLICE_FRAG: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/slice.frag.spv"));
static UNLIT_VERT: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/slice_unlit.vert.spv"));
static VALUE_FRAG: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/slice_value.frag.spv"));
static CHANNELS_FRAG: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/slice_channels.frag.spv"));
static RESOLVE_VERT: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/resolve.vert.spv"));
static RESOLVE_FRAG: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/resolve.frag.spv"));

/// The `constant_id` of `SHADING` in `slice_common.glsl`: false in the composite
/// pipeline drawn without shading, so that the lighting code is compiled out of it.
const SHADING_CONSTANT_ID: u32 = 0;

/// Which of the three pipelines (same set layout: binding 0 the atlas or the value
/// image, binding 1 the colormap).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PipelineKind {
    /// Slices, colour + opacity, blended `ONE, ONE_MINUS_SRC_ALPHA` (composite).
    Composite,
    /// Composite slices of a stack of 2–4 channels (`slice_channels.frag`: one atlas
    /// component and one colormap row per channel, densities added).
    Channels,
    /// Slices writing the sampled value into a one-channel float target with blend op
    /// `MAX` or `MIN` (MIP / minIP).
    Values(vk::BlendOp),
    /// One full-screen triangle mapping the value target through the colormap,
    /// blended `ONE, ONE_MINUS_SRC_ALPHA` over the host's target; no vertex input.
    Resolve,
}

/// Push constants of `resolve.frag` (the first 48 bytes of the shared range).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ResolvePushConstants {
    /// Unused, unused, colormap domain low, 1/(high − low).
    pub value_map: [f32; 4],
    /// Colormap entries, unused, texel alpha → log-transmittance scale, unused.
    pub colormap: [f32; 4],
    /// Draw-area offset x, y in the target; +1 for MIP, −1 for minIP; unused.
    pub area: [f32; 4],
}

/// Push constants of both slice shaders; matches `shaders/slice_common.glsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SlicePushConstants {
    /// World → clip, column major.
    pub view_proj: [f32; 16],
    /// Texel → value scale and offset, colormap domain low and 1/(high − low).
    pub value_map: [f32; 4],
    /// Colormap entries, opacity exponent Δ/d₀ (slice spacing over the table's unit
    /// distance: `a' = 1 − (1 − a)^(Δ/d₀)` in the fragment shader), the scale from the
    /// colormap's alpha texel to log-transmittance `log2(1 − a)`, then unused.
    pub colormap: [f32; 4],
    /// Headlight shading ([`ShadePush`]); all zero: off.
    pub shade: ShadePush,
}

/// Shading in the last 32 of the 128 push-constant bytes (the Vulkan minimum, and
/// lavapipe's limit): the normal matrix and the coefficients as pairs of half floats
/// (`packHalf2x16`), the shininess as an f32, and an on flag. Layout in
/// `shaders/slice_common.glsl`. Half precision of the matrix, scaled to a largest entry
/// of 1 (the normal is normalised, so the scale is free), turns the normal by ~10⁻³ rad
/// at most.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ShadePush {
    /// `packHalf2x16` pairs: N00 N01, N02 N10, N11 N12, N20 N21, N22 k_a, k_d k_s; then
    /// the shininess' f32 bits and 1 (on).
    pub words: [u32; 8],
}

impl ShadePush {
    /// True when shading is on (the flag word `slice_common.glsl` tests).
    pub fn is_on(&self) -> bool {
        self.words[7] != 0
    }

    /// Shading with `s` and `normal_from_voxel` (rows; see [`crate::core::shade`]).
    pub fn new(s: &Shading, normal_from_voxel: &NormalMatrix) -> ShadePush {
        let big = normal_from_voxel
            .iter()
            .flatten()
            .fold(0.0f32, |m, x| m.max(x.abs()));
        let scale = if big > 0.0 && big.is_finite() {
            1.0 / big
        } else {
            1.0
        };
        let n: Vec<f32> = normal_from_voxel
            .iter()
            .flatten()
            .map(|x| x * scale)
            .collect();
        let pack = |lo: f32, hi: f32| {
            half::f16::from_f32(lo).to_bits() as u32
                | (half::f16::from_f32(hi).to_bits() as u32) << 16
        };
        ShadePush {
            words: [
                pack(n[0], n[1]),
                pack(n[2], n[3]),
                pack(n[4], n[5]),
                pack(n[6], n[7]),
                pack(n[8], s.ambient),
                pack(s.diffuse, s.specular),
                s.shininess.to_bits(),
                1,
            ],
        }
    }
}

/// Where the pipeline draws.
#[derive(Clone, Copy, Debug)]
pub enum RenderTarget {
    /// Dynamic rendering (`vkCmdBeginRendering`) into one colour attachment and, with
    /// `depth_format`, a depth attachment the slices test against (read-only).
    Dynamic {
        color_format: vk::Format,
        depth_format: Option<vk::Format>,
        samples: vk::SampleCountFlags,
    },
    /// Subpass `subpass` of a host's render pass; `depth` when the subpass has a depth
    /// attachment (tested read-only; its layout may be read-only or attachment-optimal).
    RenderPass {
        render_pass: vk::RenderPass,
        subpass: u32,
        samples: vk::SampleCountFlags,
        depth: bool,
    },
}

impl RenderTarget {
    /// Dynamic rendering into `color_format`, one sample, no depth.
    pub fn dynamic(color_format: vk::Format) -> Self {
        RenderTarget::Dynamic {
            color_format,
            depth_format: None,
            samples: vk::SampleCountFlags::TYPE_1,
        }
    }

    /// True when the slices are depth-tested.
    pub fn has_depth(&self) -> bool {
        match *self {
            RenderTarget::Dynamic { depth_format, .. } => depth_format.is_some(),
            RenderTarget::RenderPass { depth, .. } => depth,
        }
    }
}

/// Pipeline, its layout and descriptor set layout.
#[derive(Debug)]
pub struct SlicePipeline {
    pub set_layout: vk::DescriptorSetLayout,
    pub layout: vk::PipelineLayout,
    /// The pipeline; for [`PipelineKind::Composite`] the one without shading.
    pub raw: vk::Pipeline,
    /// [`PipelineKind::Composite`] with headlight shading compiled in (the `SHADING`
    /// specialization constant of `slice_common.glsl`); null for the other kinds.
    pub shaded: vk::Pipeline,
}

fn shader_module(ctx: &Context, bytes: &[u8], name: &str) -> Result<vk::ShaderModule> {
    let code = ash::util::read_spv(&mut Cursor::new(bytes))
        .map_err(|e| Error::invalid(name, format!("bad SPIR-V: {e}")))?;
    let info = vk::ShaderModuleCreateInfo::default().code(&code);
    // SAFETY: valid device; `code` is SPIR-V produced by build.rs.
    let m = unsafe { ctx.device().create_shader_module(&info, None) }.vk("vkCreateShaderModule")?;
    ctx.name(m, name);
    Ok(m)
}

impl SlicePipeline {
    /// Creates set layout, pipeline layout and the composite slice pipeline for `target`.
    pub fn create(ctx: &Context, target: &RenderTarget) -> Result<SlicePipeline> {
        Self::create_kind(ctx, target, PipelineKind::Composite)
    }

    /// Creates set layout, pipeline layout and the pipeline `kind` for `target`.
    pub fn create_kind(
        ctx: &Context,
        target: &RenderTarget,
        kind: PipelineKind,
    ) -> Result<SlicePipeline> {
        let bindings = [
            vk::DescriptorSetLayoutBinding::default()
                .binding(0)
                .descriptor_type(vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
                .descriptor_count(1)
                .stage_flags(vk::ShaderStageFlags::FRAGMENT),
            vk::DescriptorSetLayoutBinding::default()
                .binding(1)
                .descriptor_type(vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
                .descriptor_count(1)
                .stage_flags(vk::ShaderStageFlags::FRAGMENT),
        ];
        let info = vk::DescriptorSetLayoutCreateInfo::default().bindings(&bindings);
        // SAFETY: valid device and create info.
        let set_layout = unsafe { ctx.device().create_descriptor_set_layout(&info, None) }
            .vk("vkCreateDescriptorSetLayout")?;
        ctx.name(set_layout, "slice set layout");
        let mut out = SlicePipeline {
            set_layout,
            layout: vk::PipelineLayout::null(),
            raw: vk::Pipeline::null(),
            shaded: vk::Pipeline::null(),
        };
        match out.create_rest(ctx, target, kind) {
            Ok(()) => Ok(out),
            Err(e) => {
                out.destroy(ctx);
                Err(e)
            }
        }
    }

    fn create_rest(
        &mut self,
        ctx: &Context,
        target: &RenderTarget,
        kind: PipelineKind,
    ) -> Result<()> {
        let ranges = [vk::PushConstantRange::default()
            .stage_flags(vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT)
            .offset(0)
            .size(size_of::<SlicePushConstants>() as u32)];
        let set_layouts = [self.set_layout];
        let info = vk::PipelineLayoutCreateInfo::default()
            .set_layouts(&set_layouts)
            .push_constant_ranges(&ranges);
        // SAFETY: valid device and create info.
        self.layout = unsafe { ctx.device().create_pipeline_layout(&info, None) }
            .vk("vkCreatePipelineLayout")?;
        ctx.name(self.layout, "slice pipeline layout");

        let (vs, fs, names) = match kind {
            PipelineKind::Composite => (SLICE_VERT, SLICE_FRAG, ["slice.vert", "slice.frag"]),
            PipelineKind::Values(_) => (
                UNLIT_VERT,
                VALUE_FRAG,
                ["slice_unlit.vert", "slice_value.frag"],
            ),
            PipelineKind::Channels => (
                UNLIT_VERT,
                CHANNELS_FRAG,
                ["slice_unlit.vert", "slice_channels.frag"],
            ),
            PipelineKind::Resolve => (RESOLVE_VERT, RESOLVE_FRAG, ["resolve.vert", "resolve.frag"]),
        };
        let vert = shader_module(ctx, vs, names[0])?;
        let frag = match shader_module(ctx, fs, names[1]) {
            Ok(f) => f,
            Err(e) => {
                // SAFETY: unused, just created.
                unsafe { ctx.device().destroy_shader_module(vert, None) };
                return Err(e);
            }
        };
        let result = self.create_pipeline(ctx, target, kind, vert, frag, false);
        let shaded = match (&result, kind) {
            (Ok(_), PipelineKind::Composite) => {
                Some(self.create_pipeline(ctx, target, kind, vert, frag, true))
            }
            _ => None,
        };
        // SAFETY: modules are only needed during pipeline creation.
        unsafe {
            ctx.device().destroy_shader_module(vert, None);
            ctx.device().destroy_shader_module(frag, None);
        }
        self.raw = result?;
        if let Some(s) = shaded {
            self.shaded = s?;
            ctx.name(self.shaded, "slice pipeline (shaded)");
        }
        ctx.name(
            self.raw,
            match kind {
                PipelineKind::Composite => "slice pipeline",
                PipelineKind::Channels => "slice channels pipeline",
                PipelineKind::Values(_) => "slice value pipeline",
                PipelineKind::Resolve => "projection resolve pipeline",
            },
        );
        Ok(())
    }

    fn create_pipeline(
        &self,
        ctx: &Context,
        target: &RenderTarget,
        kind: PipelineKind,
        vert: vk::ShaderModule,
        frag: vk::ShaderModule,
        shading: bool,
    ) -> Result<vk::Pipeline> {
        // `SHADING` as a 32-bit boolean.
        let shading_value = (shading as u32).to_ne_bytes();
        let entries = [vk::SpecializationMapEntry::default()
            .constant_id(SHADING_CONSTANT_ID)
            .offset(0)
            .size(size_of::<u32>())];
        let specialization = vk::SpecializationInfo::default()
            .map_entries(&entries)
            .data(&shading_value);
        let stages = [
            vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::VERTEX)
                .module(vert)
                .name(c"main")
                .specialization_info(&specialization),
            vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::FRAGMENT)
                .module(frag)
                .name(c"main")
                .specialization_info(&specialization),
        ];
        let vertex_bindings = [vk::VertexInputBindingDescription::default()
            .binding(0)
            .stride(size_of::<SliceVertex>() as u32)
            .input_rate(vk::VertexInputRate::VERTEX)];
        let attributes = [
            vk::VertexInputAttributeDescription::default()
                .location(0)
                .binding(0)
                .format(vk::Format::R32G32B32_SFLOAT)
                .offset(std::mem::offset_of!(SliceVertex, position) as u32),
            vk::VertexInputAttributeDescription::default()
                .location(1)
                .binding(0)
                .format(vk::Format::R32G32B32_SFLOAT)
                .offset(std::mem::offset_of!(SliceVertex, texcoord) as u32),
        ];
        let vertex_input = if kind == PipelineKind::Resolve {
            vk::PipelineVertexInputStateCreateInfo::default()
        } else {
            vk::PipelineVertexInputStateCreateInfo::default()
                .vertex_binding_descriptions(&vertex_bindings)
                .vertex_attribute_descriptions(&attributes)
        };
        let input_assembly = vk::PipelineInputAssemblyStateCreateInfo::default()
            .topology(vk::PrimitiveTopology::TRIANGLE_LIST);
        let viewport = vk::PipelineViewportStateCreateInfo::default()
            .viewport_count(1)
            .scissor_count(1);
        let raster = vk::PipelineRasterizationStateCreateInfo::default()
            .polygon_mode(vk::PolygonMode::FILL)
            .cull_mode(vk::CullModeFlags::NONE)
            .front_face(vk::FrontFace::COUNTER_CLOCKWISE)
            .line_width(1.0);
        let samples = match *target {
            RenderTarget::Dynamic { samples, .. } | RenderTarget::RenderPass { samples, .. } => {
                samples
            }
        };
        let multisample =
            vk::PipelineMultisampleStateCreateInfo::default().rasterization_samples(samples);
        // Slices are drawn back to front and composited by blending, so they never write
        // depth; with a host depth buffer they are tested against it (read-only).
        let depth = vk::PipelineDepthStencilStateCreateInfo::default()
            .depth_test_enable(
                target.has_depth()
                    && matches!(kind, PipelineKind::Composite | PipelineKind::Channels),
            )
            .depth_write_enable(false)
            .depth_compare_op(vk::CompareOp::LESS_OR_EQUAL);
        let over = vk::PipelineColorBlendAttachmentState::default()
            .blend_enable(true)
            .src_color_blend_factor(vk::BlendFactor::ONE)
            .dst_color_blend_factor(vk::BlendFactor::ONE_MINUS_SRC_ALPHA)
            .color_blend_op(vk::BlendOp::ADD)
            .src_alpha_blend_factor(vk::BlendFactor::ONE)
            .dst_alpha_blend_factor(vk::BlendFactor::ONE_MINUS_SRC_ALPHA)
            .alpha_blend_op(vk::BlendOp::ADD)
            .color_write_mask(vk::ColorComponentFlags::RGBA);
        let blend_attachments = [match kind {
            PipelineKind::Values(op) => vk::PipelineColorBlendAttachmentState::default()
                .blend_enable(true)
                .src_color_blend_factor(vk::BlendFactor::ONE)
                .dst_color_blend_factor(vk::BlendFactor::ONE)
                .color_blend_op(op)
                .src_alpha_blend_factor(vk::BlendFactor::ONE)
                .dst_alpha_blend_factor(vk::BlendFactor::ONE)
                .alpha_blend_op(op)
                .color_write_mask(vk::ColorComponentFlags::R),
            PipelineKind::Composite | PipelineKind::Channels | PipelineKind::Resolve => over,
        }];
        let blend =
            vk::PipelineColorBlendStateCreateInfo::default().attachments(&blend_attachments);
        let dynamic_states = [vk::DynamicState::VIEWPORT, vk::DynamicState::SCISSOR];
        let dynamic = vk::PipelineDynamicStateCreateInfo::default().dynamic_states(&dynamic_states);
        let formats;
        let mut rendering;
        let mut info = vk::GraphicsPipelineCreateInfo::default()
            .stages(&stages)
            .vertex_input_state(&vertex_input)
            .input_assembly_state(&input_assembly)
            .viewport_state(&viewport)
            .rasterization_state(&raster)
            .multisample_state(&multisample)
            .depth_stencil_state(&depth)
            .color_blend_state(&blend)
            .dynamic_state(&dynamic)
            .layout(self.layout);
        match *target {
            RenderTarget::Dynamic {
                color_format,
                depth_format,
                ..
            } => {
                formats = [color_format];
                rendering =
                    vk::PipelineRenderingCreateInfo::default().color_attachment_formats(&formats);
                if let Some(d) = depth_format {
                    rendering = rendering.depth_attachment_format(d);
                }
                info = info.push_next(&mut rendering);
            }
            RenderTarget::RenderPass {
                render_pass,
                subpass,
                ..
            } => {
                info = info.render_pass(render_pass).subpass(subpass);
            }
        }
        // SAFETY: everything `info` points to lives through the call.
        let pipelines = unsafe {
            ctx.device()
                .create_graphics_pipelines(vk::PipelineCache::null(), &[info], None)
        }
        .map_err(|(_, r)| Error::from_vk("vkCreateGraphicsPipelines", r))?;
        pipelines
            .into_iter()
            .next()
            .ok_or_else(|| Error::from_vk("vkCreateGraphicsPipelines", vk::Result::ERROR_UNKNOWN))
    }

    /// The pipeline to draw with: the shaded variant when shading is `on` and this
    /// kind has one.
    pub fn for_shading(&self, on: bool) -> vk::Pipeline {
        if on && self.shaded != vk::Pipeline::null() {
            self.shaded
        } else {
            self.raw
        }
    }

    /// Destroys pipeline, layout and set layout (null handles are skipped). The GPU must
    /// be done with them.
    pub fn destroy(self, ctx: &Context) {
        // SAFETY: created by us on this device; the caller guarantees they are unused.
        // Destroying a null handle is a no-op.
        unsafe {
            ctx.device().destroy_pipeline(self.shaded, None);
            ctx.device().destroy_pipeline(self.raw, None);
            ctx.device().destroy_pipeline_layout(self.layout, None);
            ctx.device()
                .destroy_descriptor_set_layout(self.set_layout, None);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ids of the boolean specialization constants of a SPIR-V module with `SpecId`
    /// `spec_id`, each with the number of instructions (other than names and
    /// decorations) that use it.
    fn bool_spec_constants(spv: &[u8], spec_id: u32) -> Vec<(u32, usize)> {
        const OP_NAME: u32 = 5;
        const OP_TYPE_BOOL: u32 = 20;
        const OP_SPEC_CONSTANT_TRUE: u32 = 48;
        const OP_SPEC_CONSTANT_FALSE: u32 = 49;
        const OP_DECORATE: u32 = 71;
        const DECORATION_SPEC_ID: u32 = 1;
        let words = ash::util::read_spv(&mut Cursor::new(spv)).unwrap();
        let mut insts = Vec::new();
        let mut at = 5; // the header
        while at < words.len() {
            let n = (words[at] >> 16) as usize;
            assert!(
                n > 0 && at + n <= words.len(),
                "malformed SPIR-V at word {at}"
            );
            insts.push((words[at] & 0xffff, &words[at + 1..at + n]));
            at += n;
        }
        let bools: Vec<u32> = insts
            .iter()
            .filter(|(op, _)| *op == OP_TYPE_BOOL)
            .map(|(_, w)| w[0])
            .collect();
        insts
            .iter()
            .filter(|(op, w)| *op == OP_DECORATE && w[1] == DECORATION_SPEC_ID && w[2] == spec_id)
            .map(|(_, w)| w[0])
            .filter(|id| {
                insts.iter().any(|(op, w)| {
                    matches!(*op, OP_SPEC_CONSTANT_TRUE | OP_SPEC_CONSTANT_FALSE)
                        && w[1] == *id
                        && bools.contains(&w[0])
                })
            })
            .map(|id| {
                let uses = insts
                    .iter()
                    .filter(|(op, w)| {
                        !matches!(
                            *op,
                            OP_NAME | OP_DECORATE | OP_SPEC_CONSTANT_TRUE | OP_SPEC_CONSTANT_FALSE
                        ) && w.contains(&id)
                    })
                    .count();
                (id, uses)
            })
            .collect()
    }

    /// The shaders that light fragments keep `SHADING` as a specialization constant:
    /// were it folded into the push-constant flag alone, llvmpipe would run the
    /// lighting code for every unshaded fragment again (3.5× slower frames).
    #[test]
    fn lighting_shaders_keep_the_shading_specialization_constant() {
        for (name, spv) in [("slice.frag", SLICE_FRAG), ("slice.vert", SLICE_VERT)] {
            let found = bool_spec_constants(spv, SHADING_CONSTANT_ID);
            assert_eq!(found.len(), 1, "{name}: boolean spec constants {found:?}");
            assert!(found[0].1 > 0, "{name}: SHADING is declared but never used");
        }
        // A shader without it is seen as such.
        assert!(bool_spec_constants(RESOLVE_FRAG, SHADING_CONSTANT_ID).is_empty());
    }
}
