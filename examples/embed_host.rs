//! A host engine embedding the renderer. It owns its device as an engine would: its own
//! `ash::Entry` and instance (the validation layer when installed, a debug messenger
//! whose messages it collects), physical device and queue family, a device created with
//! the features sparsevol documents ([`sparsevol::gpu::required_device_features`]), and
//! its own gpu-allocator `Allocator`. It lends them to sparsevol through
//! [`Context::from_host`], makes a colour target and a depth buffer, draws an opaque mesh
//! (a box) with its own pipeline, then lets sparsevol draw the volume into the same pass
//! (dynamic rendering, or with `--render-pass` a `VkRenderPass` with colour + depth
//! attachments), depth-tested read-only against the mesh, and writes the frame as PNG.
//! It destroys what it created itself, in reverse order, after sparsevol's objects.
//!
//! ```text
//! cargo run --release --example embed_host -- --out embed.png [--scale 0.5] [--front] [--render-pass]
//! ```
//! `--front` puts the box between the camera and the volume (it hides what lies behind
//! it); by default the box crosses the volume's middle. Validation messages are printed
//! and make the run fail.

use std::ffi::{CStr, c_void};
use std::sync::{Arc, Mutex};

use sparsevol::ash;

use sparsevol::ash::vk;
use sparsevol::core::bricking::{BrickingOptions, Method, prepare};
use sparsevol::core::frame::{FrameScene, Slicing, slice_frame};
use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
use sparsevol::core::{Camera, Orbit, datasets};
use sparsevol::gpu::buffer::{Buffer, BufferDesc};
use sparsevol::gpu::image::{COLOR_LAYERS, Image, ImageDesc};
use sparsevol::gpu::{
    Context, DrawView, HostHandles, REQUIRED_API_VERSION, REQUIRED_DEVICE_EXTENSIONS, RenderTarget,
    Renderer, RendererDesc, StreamDesc, memory, required_device_features,
};
use sparsevol::gpu_allocator::MemoryLocation;
use sparsevol::gpu_allocator::vulkan::{Allocation, Allocator, AllocatorCreateDesc};

static MESH_VERT: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/host_mesh.vert.spv"));
static MESH_FRAG: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/host_mesh.frag.spv"));

/// The host's colour and depth formats.
pub const COLOR: vk::Format = vk::Format::R8G8B8A8_UNORM;
pub const DEPTH: vk::Format = vk::Format::D32_SFLOAT;
/// The mesh's flat colour (exact in RGBA8).
pub const MESH_RGBA: [u8; 4] = [26, 204, 51, 255];

type Failure = Box<dyn std::error::Error>;

/// Where the box lies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BoxPlace {
    /// No mesh.
    None,
    /// A slab crossing the volume's centre.
    Crossing,
    /// A small box between the camera and the volume.
    Front,
}

/// How the host's pass is begun.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pass {
    /// `vkCmdBeginRendering` with colour + depth attachments.
    Dynamic,
    /// A `VkRenderPass` (colour + depth attachments, one subpass) and a framebuffer.
    RenderPass,
}

/// What one frame shows.
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    pub pass: Pass,
    pub width: u32,
    pub height: u32,
    /// Data-set scale of the `molecule` data set.
    pub scale: f32,
    pub mesh: BoxPlace,
    /// Draw the volume.
    pub volume: bool,
}

fn vkr<T>(r: Result<T, vk::Result>, call: &str) -> Result<T, Failure> {
    r.map_err(|e| format!("{call}: {e}").into())
}

/// Messages the host's debug messenger collected (warnings and errors).
type Messages = Mutex<Vec<String>>;

/// Records a debug-utils message in the host's [`Messages`] (the messenger's user data).
///
/// # Safety
/// Called by the Vulkan loader only: `data` is null or valid for the call; `user` points
/// to the `Messages` boxed in [`Host`], which outlives the messenger.
unsafe extern "system" fn host_debug_callback(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    _types: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user: *mut c_void,
) -> vk::Bool32 {
    // SAFETY: see the function's contract.
    let (message, log) = unsafe {
        let message = data
            .as_ref()
            .and_then(|d| d.message_as_c_str())
            .map(|m| m.to_string_lossy().into_owned())
            .unwrap_or_default();
        (message, (user as *const Messages).as_ref())
    };
    if let Some(log) = log {
        let mut log = log.lock().unwrap_or_else(|e| e.into_inner());
        log.push(format!("[{severity:?}] {message}"));
    }
    vk::FALSE
}

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// The engine's own Vulkan objects: everything here is created and destroyed by the
/// host; sparsevol only borrows it.
pub struct Host {
    entry: ash::Entry,
    instance: ash::Instance,
    debug: ash::ext::debug_utils::Instance,
    messenger: vk::DebugUtilsMessengerEXT,
    /// The messenger's user data; freed after the instance.
    messages: Box<Messages>,
    physical_device: vk::PhysicalDevice,
    queue_family: u32,
    device: Option<ash::Device>,
    queue: vk::Queue,
    allocator: Option<Arc<Mutex<Allocator>>>,
    /// Whether the validation layer is enabled.
    pub validation: bool,
}

fn messenger_info(messages: &Messages) -> vk::DebugUtilsMessengerCreateInfoEXT<'static> {
    vk::DebugUtilsMessengerCreateInfoEXT::default()
        .message_severity(
            vk::DebugUtilsMessageSeverityFlagsEXT::WARNING
                | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
        )
        .message_type(
            vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
        )
        .pfn_user_callback(Some(host_debug_callback))
        .user_data(messages as *const Messages as *mut c_void)
}

impl Host {
    /// Creates instance, messenger, device, queue and allocator. With
    /// `require_validation` a missing validation layer is an error, otherwise the layer
    /// is used when installed.
    pub fn new(require_validation: bool) -> Result<Host, Failure> {
        // SAFETY: loading the system Vulkan loader.
        let entry = unsafe { ash::Entry::load() }?;
        // SAFETY: plain queries on a loaded entry.
        let layers = vkr(
            unsafe { entry.enumerate_instance_layer_properties() },
            "vkEnumerateInstanceLayerProperties",
        )?;
        let validation = layers
            .iter()
            .any(|l| l.layer_name_as_c_str() == Ok(VALIDATION_LAYER));
        if require_validation && !validation {
            return Err(
                "the Khronos validation layer is not installed (Debian: vulkan-validationlayers)"
                    .into(),
            );
        }
        let layer_names: Vec<_> = validation
            .then_some(VALIDATION_LAYER.as_ptr())
            .into_iter()
            .collect();
        let ext_names = [ash::ext::debug_utils::NAME.as_ptr()];
        let app = vk::ApplicationInfo::default()
            .application_name(c"embed_host")
            .engine_name(c"embed_host engine")
            .api_version(REQUIRED_API_VERSION);
        let messages: Box<Messages> = Box::default();
        // Chained so instance creation and destruction are covered too.
        let mut chained = messenger_info(&messages);
        let info = vk::InstanceCreateInfo::default()
            .application_info(&app)
            .enabled_layer_names(&layer_names)
            .enabled_extension_names(&ext_names)
            .push_next(&mut chained);
        // SAFETY: `info` and what it points to live through the call.
        let instance = vkr(
            unsafe { entry.create_instance(&info, None) },
            "vkCreateInstance",
        )?;
        let debug = ash::ext::debug_utils::Instance::new(&entry, &instance);
        // SAFETY: debug-utils is enabled; the user data outlives the messenger.
        let messenger =
            match unsafe { debug.create_debug_utils_messenger(&messenger_info(&messages), None) } {
                Ok(m) => m,
                Err(e) => {
                    // SAFETY: nothing else was made from the instance.
                    unsafe { instance.destroy_instance(None) };
                    return Err(format!("vkCreateDebugUtilsMessengerEXT: {e}").into());
                }
            };
        let mut host = Host {
            entry,
            instance,
            debug,
            messenger,
            messages,
            physical_device: vk::PhysicalDevice::null(),
            queue_family: 0,
            device: None,
            queue: vk::Queue::null(),
            allocator: None,
            validation,
        };
        if let Err(e) = host.create_device() {
            host.destroy();
            return Err(e);
        }
        Ok(host)
    }

    /// Picks a physical device (`SPARSEVOL_DEVICE` filters by name) with Vulkan 1.3,
    /// sparsevol's features and a graphics queue, creates the device with those
    /// features, and the allocator.
    fn create_device(&mut self) -> Result<(), Failure> {
        let filter = std::env::var("SPARSEVOL_DEVICE")
            .ok()
            .map(|f| f.to_lowercase());
        let required = required_device_features();
        // SAFETY: valid instance.
        let devices = vkr(
            unsafe { self.instance.enumerate_physical_devices() },
            "vkEnumeratePhysicalDevices",
        )?;
        let mut seen = Vec::new();
        let picked = devices.iter().find_map(|&pd| {
            // SAFETY: `pd` comes from this instance.
            let props = unsafe { self.instance.get_physical_device_properties(pd) };
            let name = props
                .device_name_as_c_str()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            seen.push(name.clone());
            if filter
                .as_ref()
                .is_some_and(|f| !name.to_lowercase().contains(f))
                || props.api_version < REQUIRED_API_VERSION
                || !required.missing(&self.instance, pd).is_empty()
            {
                return None;
            }
            // SAFETY: as above.
            let families = unsafe {
                self.instance
                    .get_physical_device_queue_family_properties(pd)
            };
            let family = families
                .iter()
                .position(|f| f.queue_flags.contains(vk::QueueFlags::GRAPHICS))?;
            Some((pd, family as u32))
        });
        let Some((pd, family)) = picked else {
            return Err(format!(
                "no Vulkan 1.3 device with sparsevol's features and a graphics queue (seen: {})",
                seen.join(", ")
            )
            .into());
        };
        self.physical_device = pd;
        self.queue_family = family;
        let priorities = [1.0f32];
        let queues = [vk::DeviceQueueCreateInfo::default()
            .queue_family_index(family)
            .queue_priorities(&priorities)];
        // The engine's own features would be set on these structs too.
        let mut features = required;
        let extensions: Vec<_> = REQUIRED_DEVICE_EXTENSIONS
            .iter()
            .map(|e| e.as_ptr())
            .collect();
        let info = vk::DeviceCreateInfo::default()
            .queue_create_infos(&queues)
            .enabled_extension_names(&extensions)
            .push_next(&mut features.vulkan12)
            .push_next(&mut features.vulkan13);
        // SAFETY: `pd` is of this instance; `info` lives through the call.
        let device = vkr(
            unsafe { self.instance.create_device(pd, &info, None) },
            "vkCreateDevice",
        )?;
        // SAFETY: family and index were requested at creation.
        self.queue = unsafe { device.get_device_queue(family, 0) };
        self.device = Some(device.clone());
        let allocator = Allocator::new(&AllocatorCreateDesc {
            instance: self.instance.clone(),
            device,
            physical_device: pd,
            debug_settings: Default::default(),
            buffer_device_address: false,
            allocation_sizes: Default::default(),
        })?;
        self.allocator = Some(Arc::new(Mutex::new(allocator)));
        Ok(())
    }

    /// Messages the messenger collected so far (and those sparsevol logged on the
    /// borrowed context), removed.
    pub fn take_messages(&self) -> Vec<String> {
        std::mem::take(&mut *self.messages.lock().unwrap_or_else(|e| e.into_inner()))
    }

    fn push_message(&self, m: String) {
        self.messages
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(m);
    }

    /// Sends `text` through `vkSubmitDebugUtilsMessageEXT` as a validation error, the
    /// way the layer reports one: proof that the messenger feeds [`Host::take_messages`].
    pub fn inject_message(&self, text: &CStr) {
        let data = vk::DebugUtilsMessengerCallbackDataEXT::default().message(text);
        // SAFETY: valid instance with debug-utils; `data` lives through the call.
        unsafe {
            self.debug.submit_debug_utils_message(
                vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
                vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION,
                &data,
            )
        };
    }

    /// Renders one frame with sparsevol borrowing the host's device, and tears down
    /// sparsevol's and the frame's objects again (also after an error).
    pub fn render(&self, frame: &Frame) -> Result<image::RgbaImage, Failure> {
        let (Some(device), Some(allocator)) = (&self.device, &self.allocator) else {
            return Err("the host has no device".into());
        };
        // SAFETY: the handles belong together, the device was created with sparsevol's
        // required features (above), and all of them outlive `ctx` and what is made
        // with it (destroyed below, before this returns). Nothing else submits.
        let ctx = unsafe {
            Context::from_host(HostHandles {
                entry: self.entry.clone(),
                instance: self.instance.clone(),
                physical_device: self.physical_device,
                device: device.clone(),
                queue_family: self.queue_family,
                queue: self.queue,
                allocator: allocator.clone(),
                debug_utils: true,
            })
        }?;
        let mut made = Made::default();
        let result = render_with(&ctx, frame, &mut made);
        // Teardown in reverse order, also after errors.
        if let Err(e) = ctx.wait_idle() {
            self.push_message(format!("[host] wait idle: {e}"));
        }
        made.destroy(&ctx);
        // What sparsevol logged on the borrowed context counts like a layer message.
        for m in ctx.validation_log().take() {
            self.push_message(m);
        }
        // SAFETY: a borrowed context destroys nothing.
        unsafe { ctx.destroy() };
        result
    }

    /// Destroys what the host created, in reverse order: allocator (live allocations are
    /// reported as leaks), device, messenger, instance, then the messenger's log.
    /// Returns every message collected and not taken yet.
    pub fn destroy(mut self) -> Vec<String> {
        if let Some(d) = &self.device {
            // SAFETY: valid device; nothing else submits.
            if let Err(e) = unsafe { d.device_wait_idle() } {
                self.push_message(format!("[host] wait idle: {e}"));
            }
        }
        if let Some(a) = self.allocator.take() {
            match Arc::try_unwrap(a) {
                Ok(a) => {
                    let a = a.into_inner().unwrap_or_else(|e| e.into_inner());
                    let live = a.generate_report().allocations;
                    if !live.is_empty() {
                        let names: Vec<_> = live.iter().map(|x| x.name.clone()).collect();
                        self.push_message(format!("[host] leak: {names:?}"));
                    }
                }
                Err(_) => self.push_message("[host] allocator still shared".into()),
            }
        }
        // SAFETY: we created device, messenger and instance; all their objects are
        // destroyed (the allocator freed its memory above). Reverse order of creation.
        unsafe {
            if let Some(d) = self.device.take() {
                d.destroy_device(None);
            }
            self.debug
                .destroy_debug_utils_messenger(self.messenger, None);
            self.instance.destroy_instance(None);
        }
        // The instance (and its chained messenger) is gone: the log may go too.
        let messages = self.take_messages();
        drop(self.messages);
        drop(self.entry);
        messages
    }
}

/// The host's depth image: its own image, memory (from the shared allocator) and view.
struct DepthBuffer {
    image: vk::Image,
    view: vk::ImageView,
    allocation: Option<Allocation>,
}

impl DepthBuffer {
    fn create(ctx: &Context, w: u32, h: u32) -> Result<DepthBuffer, Failure> {
        let d = ctx.device();
        let info = vk::ImageCreateInfo::default()
            .image_type(vk::ImageType::TYPE_2D)
            .format(DEPTH)
            .extent(vk::Extent3D {
                width: w,
                height: h,
                depth: 1,
            })
            .mip_levels(1)
            .array_layers(1)
            .samples(vk::SampleCountFlags::TYPE_1)
            .tiling(vk::ImageTiling::OPTIMAL)
            .usage(vk::ImageUsageFlags::DEPTH_STENCIL_ATTACHMENT)
            .initial_layout(vk::ImageLayout::UNDEFINED);
        // SAFETY: valid device and create info.
        let image = vkr(unsafe { d.create_image(&info, None) }, "vkCreateImage")?;
        let mut depth = DepthBuffer {
            image,
            view: vk::ImageView::null(),
            allocation: None,
        };
        // SAFETY: the image was just created on this device.
        let req = unsafe { d.get_image_memory_requirements(image) };
        let allocation = memory::allocate(ctx, "host depth", req, MemoryLocation::GpuOnly, false);
        let allocation = match allocation {
            Ok(a) => a,
            Err(e) => {
                depth.destroy(ctx);
                return Err(e.into());
            }
        };
        // SAFETY: fresh image, allocation satisfying its requirements, bound once.
        let bound = unsafe { d.bind_image_memory(image, allocation.memory(), allocation.offset()) };
        depth.allocation = Some(allocation);
        if let Err(e) = vkr(bound, "vkBindImageMemory") {
            depth.destroy(ctx);
            return Err(e);
        }
        let view_info = vk::ImageViewCreateInfo::default()
            .image(image)
            .view_type(vk::ImageViewType::TYPE_2D)
            .format(DEPTH)
            .subresource_range(depth_range());
        // SAFETY: the image is bound; the view matches it.
        match vkr(
            unsafe { d.create_image_view(&view_info, None) },
            "vkCreateImageView",
        ) {
            Ok(v) => depth.view = v,
            Err(e) => {
                depth.destroy(ctx);
                return Err(e);
            }
        }
        ctx.name(image, "host depth");
        Ok(depth)
    }

    fn destroy(mut self, ctx: &Context) {
        // SAFETY: ours, unused (the device is idle); null handles are no-ops.
        unsafe { ctx.device().destroy_image_view(self.view, None) };
        if let Some(a) = self.allocation.take() {
            memory::free(ctx, a);
        }
        // SAFETY: as above; its memory was freed just before.
        unsafe { ctx.device().destroy_image(self.image, None) };
    }
}

fn depth_range() -> vk::ImageSubresourceRange {
    vk::ImageSubresourceRange {
        aspect_mask: vk::ImageAspectFlags::DEPTH,
        base_mip_level: 0,
        level_count: 1,
        base_array_layer: 0,
        layer_count: 1,
    }
}

/// The host's opaque-mesh pipeline: depth test and write on, no blending.
struct MeshPipeline {
    layout: vk::PipelineLayout,
    raw: vk::Pipeline,
}

impl MeshPipeline {
    /// For dynamic rendering (`render_pass` null) or subpass 0 of `render_pass`.
    fn create(ctx: &Context, render_pass: vk::RenderPass) -> Result<MeshPipeline, Failure> {
        let d = ctx.device();
        let ranges = [vk::PushConstantRange::default()
            .stage_flags(vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT)
            .size(80)];
        let info = vk::PipelineLayoutCreateInfo::default().push_constant_ranges(&ranges);
        // SAFETY: valid device and create info.
        let layout = vkr(
            unsafe { d.create_pipeline_layout(&info, None) },
            "vkCreatePipelineLayout",
        )?;
        let mut p = MeshPipeline {
            layout,
            raw: vk::Pipeline::null(),
        };
        match p.create_pipeline(ctx, render_pass) {
            Ok(raw) => {
                p.raw = raw;
                Ok(p)
            }
            Err(e) => {
                p.destroy(ctx);
                Err(e)
            }
        }
    }

    fn create_pipeline(
        &self,
        ctx: &Context,
        render_pass: vk::RenderPass,
    ) -> Result<vk::Pipeline, Failure> {
        let d = ctx.device();
        let module = |bytes: &[u8]| -> Result<vk::ShaderModule, Failure> {
            let code = sparsevol::ash::util::read_spv(&mut std::io::Cursor::new(bytes))?;
            let info = vk::ShaderModuleCreateInfo::default().code(&code);
            // SAFETY: valid device; SPIR-V from build.rs.
            vkr(
                unsafe { d.create_shader_module(&info, None) },
                "vkCreateShaderModule",
            )
        };
        let vert = module(MESH_VERT)?;
        let frag = match module(MESH_FRAG) {
            Ok(f) => f,
            Err(e) => {
                // SAFETY: unused, just created.
                unsafe { d.destroy_shader_module(vert, None) };
                return Err(e);
            }
        };
        let stages = [
            vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::VERTEX)
                .module(vert)
                .name(c"main"),
            vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::FRAGMENT)
                .module(frag)
                .name(c"main"),
        ];
        let bindings = [vk::VertexInputBindingDescription::default()
            .binding(0)
            .stride(12)
            .input_rate(vk::VertexInputRate::VERTEX)];
        let attributes = [vk::VertexInputAttributeDescription::default()
            .location(0)
            .binding(0)
            .format(vk::Format::R32G32B32_SFLOAT)];
        let vertex_input = vk::PipelineVertexInputStateCreateInfo::default()
            .vertex_binding_descriptions(&bindings)
            .vertex_attribute_descriptions(&attributes);
        let input_assembly = vk::PipelineInputAssemblyStateCreateInfo::default()
            .topology(vk::PrimitiveTopology::TRIANGLE_LIST);
        let viewport = vk::PipelineViewportStateCreateInfo::default()
            .viewport_count(1)
            .scissor_count(1);
        let raster = vk::PipelineRasterizationStateCreateInfo::default()
            .polygon_mode(vk::PolygonMode::FILL)
            .cull_mode(vk::CullModeFlags::NONE)
            .line_width(1.0);
        let multisample = vk::PipelineMultisampleStateCreateInfo::default()
            .rasterization_samples(vk::SampleCountFlags::TYPE_1);
        let depth = vk::PipelineDepthStencilStateCreateInfo::default()
            .depth_test_enable(true)
            .depth_write_enable(true)
            .depth_compare_op(vk::CompareOp::LESS);
        let blend_attachments = [vk::PipelineColorBlendAttachmentState::default()
            .blend_enable(false)
            .color_write_mask(vk::ColorComponentFlags::RGBA)];
        let blend =
            vk::PipelineColorBlendStateCreateInfo::default().attachments(&blend_attachments);
        let dynamic_states = [vk::DynamicState::VIEWPORT, vk::DynamicState::SCISSOR];
        let dynamic = vk::PipelineDynamicStateCreateInfo::default().dynamic_states(&dynamic_states);
        let formats = [COLOR];
        let mut rendering = vk::PipelineRenderingCreateInfo::default()
            .color_attachment_formats(&formats)
            .depth_attachment_format(DEPTH);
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
        info = if render_pass == vk::RenderPass::null() {
            info.push_next(&mut rendering)
        } else {
            info.render_pass(render_pass).subpass(0)
        };
        // SAFETY: everything `info` points to lives through the call.
        let made = unsafe { d.create_graphics_pipelines(vk::PipelineCache::null(), &[info], None) };
        // SAFETY: modules are only needed during creation.
        unsafe {
            d.destroy_shader_module(vert, None);
            d.destroy_shader_module(frag, None);
        }
        let pipelines = made.map_err(|(_, r)| format!("vkCreateGraphicsPipelines: {r}"))?;
        Ok(pipelines[0])
    }

    fn destroy(self, ctx: &Context) {
        // SAFETY: ours, unused; null handles are no-ops.
        unsafe {
            ctx.device().destroy_pipeline(self.raw, None);
            ctx.device().destroy_pipeline_layout(self.layout, None);
        }
    }
}

/// 36 vertices (12 triangles) of the box `lo..hi`.
fn box_vertices(lo: [f32; 3], hi: [f32; 3]) -> Vec<[f32; 3]> {
    let c = |i: usize| {
        [
            if i & 1 == 0 { lo[0] } else { hi[0] },
            if i & 2 == 0 { lo[1] } else { hi[1] },
            if i & 4 == 0 { lo[2] } else { hi[2] },
        ]
    };
    let faces = [
        [0, 1, 3, 2],
        [4, 6, 7, 5],
        [0, 4, 5, 1],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 5, 7, 3],
    ];
    faces
        .iter()
        .flat_map(|f| [f[0], f[1], f[2], f[0], f[2], f[3]])
        .map(c)
        .collect()
}

/// What the host made, destroyed in reverse order.
#[derive(Default)]
struct Made {
    renderer: Option<Renderer>,
    pool: vk::CommandPool,
    readback: Option<Buffer>,
    vertices: Option<Buffer>,
    mesh: Option<MeshPipeline>,
    framebuffer: vk::Framebuffer,
    render_pass: vk::RenderPass,
    depth: Option<DepthBuffer>,
    color: Option<Image>,
}

impl Made {
    fn destroy(self, ctx: &Context) {
        if let Some(r) = self.renderer {
            // SAFETY: the device is idle.
            unsafe { r.destroy(ctx) };
        }
        // SAFETY: ours; null is a no-op; the device is idle.
        unsafe { ctx.device().destroy_command_pool(self.pool, None) };
        for b in [self.readback, self.vertices].into_iter().flatten() {
            b.destroy(ctx);
        }
        if let Some(m) = self.mesh {
            m.destroy(ctx);
        }
        // SAFETY: ours, unused (the device is idle); null handles are no-ops. The
        // renderer's and the mesh's pipelines made against the pass are gone already.
        unsafe {
            ctx.device().destroy_framebuffer(self.framebuffer, None);
            ctx.device().destroy_render_pass(self.render_pass, None);
        }
        if let Some(d) = self.depth {
            d.destroy(ctx);
        }
        if let Some(c) = self.color {
            c.destroy(ctx);
        }
    }
}

fn render_with(ctx: &Context, f: &Frame, made: &mut Made) -> Result<image::RgbaImage, Failure> {
    let (w, h) = (f.width, f.height);
    let d = ctx.device();

    // The volume side, all on the CPU.
    let volume = datasets::generate("molecule", f.scale, 1, &|_, _| {})?;
    let tf = datasets::default_colormap("molecule", &volume)?;
    let pyramid = Pyramid::build(&volume, PyramidOptions::default(), &|_, _| {})?;
    let mut opts = BrickingOptions {
        method: Method::Amr,
        ..Default::default()
    };
    opts.pack.texel_bytes = volume.voxel_type().texel_size() as u32;
    opts.pack.max_extent = ctx.properties().limits.max_image_dimension3_d;
    let prepared = prepare(&volume, &pyramid, &tf, &opts)?;
    let bounds = volume.world_bounds();
    let cam = Camera::orbit(bounds, Orbit::default(), w as f32 / h as f32);
    let volume = Arc::new(volume);

    // The host's own objects.
    made.color = Some(Image::create(
        ctx,
        &ImageDesc {
            name: "host colour",
            image_type: vk::ImageType::TYPE_2D,
            format: COLOR,
            extent: vk::Extent3D {
                width: w,
                height: h,
                depth: 1,
            },
            usage: vk::ImageUsageFlags::COLOR_ATTACHMENT | vk::ImageUsageFlags::TRANSFER_SRC,
        },
    )?);
    made.depth = Some(DepthBuffer::create(ctx, w, h)?);
    if f.pass == Pass::RenderPass {
        made.render_pass = create_render_pass(ctx)?;
        let views = [
            made.color
                .as_ref()
                .map_or(vk::ImageView::null(), |c| c.view),
            made.depth
                .as_ref()
                .map_or(vk::ImageView::null(), |d| d.view),
        ];
        let info = vk::FramebufferCreateInfo::default()
            .render_pass(made.render_pass)
            .attachments(&views)
            .width(w)
            .height(h)
            .layers(1);
        // SAFETY: views of this device, compatible with the render pass.
        made.framebuffer = vkr(
            unsafe { d.create_framebuffer(&info, None) },
            "vkCreateFramebuffer",
        )?;
        ctx.name(made.render_pass, "host render pass");
        ctx.name(made.framebuffer, "host framebuffer");
    }
    made.mesh = Some(MeshPipeline::create(ctx, made.render_pass)?);
    let (lo, hi) = (glam::Vec3::from(bounds.0), glam::Vec3::from(bounds.1));
    let (centre, ext) = ((lo + hi) * 0.5, hi - lo);
    let (blo, bhi) = match f.mesh {
        BoxPlace::Front => {
            let c = centre + (cam.eye - centre) * 0.6;
            (c - ext * 0.08, c + ext * 0.08)
        }
        _ => {
            let half = glam::Vec3::new(ext.x * 0.7, ext.y * 0.04, ext.z * 0.7);
            (centre - half, centre + half)
        }
    };
    let verts = box_vertices(blo.into(), bhi.into());
    let mut vb = Buffer::create(
        ctx,
        &BufferDesc {
            name: "host mesh vertices",
            size: (verts.len() * 12) as u64,
            usage: vk::BufferUsageFlags::VERTEX_BUFFER,
            location: MemoryLocation::CpuToGpu,
        },
    )?;
    vb.mapped_mut()?
        .copy_from_slice(bytemuck::cast_slice(verts.as_slice()));
    made.vertices = Some(vb);
    made.readback = Some(Buffer::create(
        ctx,
        &BufferDesc {
            name: "host readback",
            size: w as u64 * h as u64 * 4,
            usage: vk::BufferUsageFlags::TRANSFER_DST,
            location: MemoryLocation::GpuToCpu,
        },
    )?);
    let info = vk::CommandPoolCreateInfo::default()
        .queue_family_index(ctx.queue_family())
        .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
    // SAFETY: valid device and create info.
    made.pool = vkr(
        unsafe { d.create_command_pool(&info, None) },
        "vkCreateCommandPool",
    )?;
    let info = vk::CommandBufferAllocateInfo::default()
        .command_pool(made.pool)
        .level(vk::CommandBufferLevel::PRIMARY)
        .command_buffer_count(1);
    // SAFETY: the pool is ours.
    let cb = vkr(
        unsafe { d.allocate_command_buffers(&info) },
        "vkAllocateCommandBuffers",
    )?[0];

    // The renderer, for the host's colour + depth pass.
    made.renderer = Some(Renderer::new(
        ctx,
        &RendererDesc {
            target: match f.pass {
                Pass::Dynamic => RenderTarget::Dynamic {
                    color_format: COLOR,
                    depth_format: Some(DEPTH),
                    samples: vk::SampleCountFlags::TYPE_1,
                },
                Pass::RenderPass => RenderTarget::RenderPass {
                    render_pass: made.render_pass,
                    subpass: 0,
                    samples: vk::SampleCountFlags::TYPE_1,
                    depth: true,
                },
            },
            stream: StreamDesc::default(),
            frames_in_flight: 1,
            blend: Default::default(),
        },
    )?);
    let Made {
        renderer: Some(renderer),
        color: Some(color),
        depth: Some(depth),
        mesh: Some(mesh),
        vertices: Some(vertices),
        readback: Some(readback),
        ..
    } = made
    else {
        return Err("host objects missing".into());
    };
    renderer.set_volume(ctx, volume.clone(), &prepared.tree.bricks, &prepared.layout)?;
    renderer.set_colormap(ctx, &tf, tf.unit_distance(volume.spacing()))?;

    // One command buffer per submission; each signals the renderer's timeline.
    let submit = |renderer: &mut Renderer,
                  record: &mut dyn FnMut(&mut Renderer) -> Result<(), Failure>|
     -> Result<(), Failure> {
        // SAFETY: the command buffer is ours and idle (every submission is waited for).
        unsafe {
            vkr(
                d.reset_command_buffer(cb, vk::CommandBufferResetFlags::empty()),
                "vkResetCommandBuffer",
            )?;
            vkr(
                d.begin_command_buffer(cb, &vk::CommandBufferBeginInfo::default()),
                "vkBeginCommandBuffer",
            )?;
        }
        let recorded = record(renderer);
        // SAFETY: recording; ended even after an error so the buffer can reset.
        let ended = vkr(unsafe { d.end_command_buffer(cb) }, "vkEndCommandBuffer");
        recorded?;
        ended?;
        let signal = renderer.end_submission();
        let cbs = [vk::CommandBufferSubmitInfo::default().command_buffer(cb)];
        let signals = [signal.submit_info()];
        let info = vk::SubmitInfo2::default()
            .command_buffer_infos(&cbs)
            .signal_semaphore_infos(&signals);
        // SAFETY: recorded; the timeline value is new.
        if let Err(e) = unsafe { d.queue_submit2(ctx.queue(), &[info], vk::Fence::null()) } {
            renderer.signal_on_host(ctx, signal.value);
            return Err(format!("vkQueueSubmit2: {e}").into());
        }
        renderer.wait_for(ctx, signal.value)?;
        Ok(())
    };

    // Uploads, one staging chunk per submission (an engine spreads them over frames).
    while renderer.has_pending_uploads() {
        submit(renderer, &mut |r| {
            // SAFETY: outside a pass; submitted in order with the renderer's signal.
            unsafe { r.record_uploads(ctx, cb) }?;
            Ok(())
        })?;
    }
    renderer.poll(ctx)?;
    let scene = FrameScene {
        tree: &prepared.tree,
        layout: renderer.layout(),
        world_from_voxel: volume.world_from_voxel(),
        bounds,
        drawable: Some(renderer.drawable()),
    };
    let geo = slice_frame(&scene, &cam, Slicing::Count(300));
    renderer.set_geometry(ctx, &geo)?;

    let area = vk::Rect2D {
        offset: vk::Offset2D { x: 0, y: 0 },
        extent: vk::Extent2D {
            width: w,
            height: h,
        },
    };
    let view_proj = cam.view_projection();
    let (color_raw, color_view, color_extent) = (color.raw, color.view, color.extent);
    let (depth_image, depth_view) = (depth.image, depth.view);
    let (mesh_layout, mesh_raw) = (mesh.layout, mesh.raw);
    let (render_pass, framebuffer) = (made.render_pass, made.framebuffer);
    let (vb_raw, rb_raw) = (vertices.raw, readback.raw);
    let n_verts = verts.len() as u32;
    submit(renderer, &mut |r| {
        let to_attachments = [
            vk::ImageMemoryBarrier2::default()
                .src_stage_mask(vk::PipelineStageFlags2::NONE)
                .dst_stage_mask(vk::PipelineStageFlags2::COLOR_ATTACHMENT_OUTPUT)
                .dst_access_mask(
                    vk::AccessFlags2::COLOR_ATTACHMENT_READ
                        | vk::AccessFlags2::COLOR_ATTACHMENT_WRITE,
                )
                .old_layout(vk::ImageLayout::UNDEFINED)
                .new_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
                .image(color_raw)
                .subresource_range(sparsevol::gpu::image::COLOR_RANGE),
            vk::ImageMemoryBarrier2::default()
                .src_stage_mask(vk::PipelineStageFlags2::NONE)
                .dst_stage_mask(
                    vk::PipelineStageFlags2::EARLY_FRAGMENT_TESTS
                        | vk::PipelineStageFlags2::LATE_FRAGMENT_TESTS,
                )
                .dst_access_mask(
                    vk::AccessFlags2::DEPTH_STENCIL_ATTACHMENT_READ
                        | vk::AccessFlags2::DEPTH_STENCIL_ATTACHMENT_WRITE,
                )
                .old_layout(vk::ImageLayout::UNDEFINED)
                .new_layout(vk::ImageLayout::DEPTH_ATTACHMENT_OPTIMAL)
                .image(depth_image)
                .subresource_range(depth_range()),
        ];
        let colors = [vk::RenderingAttachmentInfo::default()
            .image_view(color_view)
            .image_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
            .load_op(vk::AttachmentLoadOp::CLEAR)
            .store_op(vk::AttachmentStoreOp::STORE)
            .clear_value(vk::ClearValue {
                color: vk::ClearColorValue {
                    float32: [0.0, 0.0, 0.0, 1.0],
                },
            })];
        let depth_attachment = vk::RenderingAttachmentInfo::default()
            .image_view(depth_view)
            .image_layout(vk::ImageLayout::DEPTH_ATTACHMENT_OPTIMAL)
            .load_op(vk::AttachmentLoadOp::CLEAR)
            .store_op(vk::AttachmentStoreOp::DONT_CARE)
            .clear_value(vk::ClearValue {
                depth_stencil: vk::ClearDepthStencilValue {
                    depth: 1.0,
                    stencil: 0,
                },
            });
        let rendering = vk::RenderingInfo::default()
            .render_area(area)
            .layer_count(1)
            .color_attachments(&colors)
            .depth_attachment(&depth_attachment);
        let mut push = [0f32; 20];
        push[..16].copy_from_slice(&view_proj.to_cols_array());
        for (i, c) in MESH_RGBA.iter().enumerate() {
            push[16 + i] = *c as f32 / 255.0;
        }
        let clears = [colors[0].clear_value, depth_attachment.clear_value];
        let begin_pass = vk::RenderPassBeginInfo::default()
            .render_pass(render_pass)
            .framebuffer(framebuffer)
            .render_area(area)
            .clear_values(&clears);
        // SAFETY: recording outside, then inside the host's pass; all handles alive.
        unsafe {
            if f.pass == Pass::Dynamic {
                d.cmd_pipeline_barrier2(
                    cb,
                    &vk::DependencyInfo::default().image_memory_barriers(&to_attachments),
                );
                d.cmd_begin_rendering(cb, &rendering);
            } else {
                // The pass's attachment descriptions do the layout transitions.
                d.cmd_begin_render_pass(cb, &begin_pass, vk::SubpassContents::INLINE);
            }
            d.cmd_set_viewport(
                cb,
                0,
                &[vk::Viewport {
                    x: 0.0,
                    y: 0.0,
                    width: w as f32,
                    height: h as f32,
                    min_depth: 0.0,
                    max_depth: 1.0,
                }],
            );
            d.cmd_set_scissor(cb, 0, &[area]);
            if f.mesh != BoxPlace::None {
                d.cmd_bind_pipeline(cb, vk::PipelineBindPoint::GRAPHICS, mesh_raw);
                d.cmd_push_constants(
                    cb,
                    mesh_layout,
                    vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT,
                    0,
                    bytemuck::cast_slice(&push),
                );
                d.cmd_bind_vertex_buffers(cb, 0, &[vb_raw], &[0]);
                d.cmd_draw(cb, n_verts, 1, 0, 0);
            }
            if f.volume {
                r.record_draw(ctx, cb, &DrawView { view_proj, area })?;
            }
            if f.pass == Pass::Dynamic {
                d.cmd_end_rendering(cb);
            } else {
                d.cmd_end_render_pass(cb);
            }
            let to_copy = [vk::ImageMemoryBarrier2::default()
                .src_stage_mask(vk::PipelineStageFlags2::COLOR_ATTACHMENT_OUTPUT)
                .src_access_mask(vk::AccessFlags2::COLOR_ATTACHMENT_WRITE)
                .dst_stage_mask(vk::PipelineStageFlags2::COPY)
                .dst_access_mask(vk::AccessFlags2::TRANSFER_READ)
                .old_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
                .new_layout(vk::ImageLayout::TRANSFER_SRC_OPTIMAL)
                .image(color_raw)
                .subresource_range(sparsevol::gpu::image::COLOR_RANGE)];
            d.cmd_pipeline_barrier2(
                cb,
                &vk::DependencyInfo::default().image_memory_barriers(&to_copy),
            );
            let region = vk::BufferImageCopy::default()
                .image_subresource(COLOR_LAYERS)
                .image_extent(color_extent);
            d.cmd_copy_image_to_buffer(
                cb,
                color_raw,
                vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                rb_raw,
                &[region],
            );
            let to_host = [vk::MemoryBarrier2::default()
                .src_stage_mask(vk::PipelineStageFlags2::COPY)
                .src_access_mask(vk::AccessFlags2::TRANSFER_WRITE)
                .dst_stage_mask(vk::PipelineStageFlags2::HOST)
                .dst_access_mask(vk::AccessFlags2::HOST_READ)];
            d.cmd_pipeline_barrier2(cb, &vk::DependencyInfo::default().memory_barriers(&to_host));
        }
        Ok(())
    })?;
    let pixels = readback.mapped()?.to_vec();
    image::RgbaImage::from_raw(w, h, pixels).ok_or_else(|| "readback too small".into())
}

/// Colour (cleared, stored, left in `COLOR_ATTACHMENT_OPTIMAL` like the dynamic path)
/// and depth (cleared, not stored) attachments, one subpass, with the external
/// dependencies of a pass whose result is copied afterwards.
fn create_render_pass(ctx: &Context) -> Result<vk::RenderPass, Failure> {
    let attachments = [
        vk::AttachmentDescription::default()
            .format(COLOR)
            .samples(vk::SampleCountFlags::TYPE_1)
            .load_op(vk::AttachmentLoadOp::CLEAR)
            .store_op(vk::AttachmentStoreOp::STORE)
            .stencil_load_op(vk::AttachmentLoadOp::DONT_CARE)
            .stencil_store_op(vk::AttachmentStoreOp::DONT_CARE)
            .initial_layout(vk::ImageLayout::UNDEFINED)
            .final_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL),
        vk::AttachmentDescription::default()
            .format(DEPTH)
            .samples(vk::SampleCountFlags::TYPE_1)
            .load_op(vk::AttachmentLoadOp::CLEAR)
            .store_op(vk::AttachmentStoreOp::DONT_CARE)
            .stencil_load_op(vk::AttachmentLoadOp::DONT_CARE)
            .stencil_store_op(vk::AttachmentStoreOp::DONT_CARE)
            .initial_layout(vk::ImageLayout::UNDEFINED)
            .final_layout(vk::ImageLayout::DEPTH_STENCIL_ATTACHMENT_OPTIMAL),
    ];
    let color_refs = [vk::AttachmentReference {
        attachment: 0,
        layout: vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL,
    }];
    let depth_ref = vk::AttachmentReference {
        attachment: 1,
        layout: vk::ImageLayout::DEPTH_STENCIL_ATTACHMENT_OPTIMAL,
    };
    let subpasses = [vk::SubpassDescription::default()
        .pipeline_bind_point(vk::PipelineBindPoint::GRAPHICS)
        .color_attachments(&color_refs)
        .depth_stencil_attachment(&depth_ref)];
    let attachment_stages = vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT
        | vk::PipelineStageFlags::EARLY_FRAGMENT_TESTS
        | vk::PipelineStageFlags::LATE_FRAGMENT_TESTS;
    let dependencies = [
        vk::SubpassDependency::default()
            .src_subpass(vk::SUBPASS_EXTERNAL)
            .dst_subpass(0)
            .src_stage_mask(attachment_stages)
            .dst_stage_mask(attachment_stages)
            .dst_access_mask(
                vk::AccessFlags::COLOR_ATTACHMENT_WRITE
                    | vk::AccessFlags::COLOR_ATTACHMENT_READ
                    | vk::AccessFlags::DEPTH_STENCIL_ATTACHMENT_READ
                    | vk::AccessFlags::DEPTH_STENCIL_ATTACHMENT_WRITE,
            ),
        vk::SubpassDependency::default()
            .src_subpass(0)
            .dst_subpass(vk::SUBPASS_EXTERNAL)
            .src_stage_mask(vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT)
            .src_access_mask(vk::AccessFlags::COLOR_ATTACHMENT_WRITE)
            .dst_stage_mask(vk::PipelineStageFlags::TRANSFER)
            .dst_access_mask(vk::AccessFlags::TRANSFER_READ),
    ];
    let info = vk::RenderPassCreateInfo::default()
        .attachments(&attachments)
        .subpasses(&subpasses)
        .dependencies(&dependencies);
    // SAFETY: valid device; `info` lives through the call.
    vkr(
        unsafe { ctx.device().create_render_pass(&info, None) },
        "vkCreateRenderPass",
    )
}

fn main() -> Result<(), Failure> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut out = std::path::PathBuf::from("embed.png");
    let mut frame = Frame {
        pass: Pass::Dynamic,
        width: 764,
        height: 793,
        scale: 0.5,
        mesh: BoxPlace::Crossing,
        volume: true,
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--out" => out = it.next().ok_or("--out needs FILE.png")?.into(),
            "--scale" => frame.scale = it.next().ok_or("--scale needs a number")?.parse()?,
            "--front" => frame.mesh = BoxPlace::Front,
            "--render-pass" => frame.pass = Pass::RenderPass,
            other => return Err(format!("unknown argument `{other}`").into()),
        }
    }
    let host = Host::new(false)?;
    if !host.validation {
        eprintln!("embed_host: the validation layer is not installed; running without it");
    }
    let result = host.render(&frame);
    // sparsevol's objects are gone (`render` destroyed them); now the host's own.
    let log = host.destroy();
    for m in &log {
        eprintln!("validation: {m}");
    }
    if !log.is_empty() {
        return Err(format!("{} validation messages", log.len()).into());
    }
    let img = result?;
    sparsevol::headless::save_png(&img, &out)?;
    println!("wrote {} ({}x{})", out.display(), img.width(), img.height());
    Ok(())
}
