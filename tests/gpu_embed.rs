//! Embedding: a host engine lends its instance, device, queue and allocator; the
//! renderer is built against the host's render pass and records into the host's
//! command buffer. The result equals the offscreen path's, the host's objects survive
//! the renderer's destruction, and validation stays silent.

mod gpu_common;

use gpu_common::*;
use sparsevol::ash::vk;
use sparsevol::gpu::buffer::{Buffer, BufferDesc};
use sparsevol::gpu::image::{COLOR_LAYERS, Image, ImageDesc};
use sparsevol::gpu::{
    Context, DrawView, HostHandles, Offscreen, OffscreenDesc, RenderTarget, Renderer, RendererDesc,
    TargetFormat,
};
use sparsevol::gpu_allocator::MemoryLocation;

const W: u32 = 96;
const H: u32 = 80;
const FORMAT: vk::Format = vk::Format::R8G8B8A8_UNORM;

fn vkc<T>(r: Result<T, vk::Result>, call: &str) -> T {
    r.unwrap_or_else(|e| panic!("{call}: {e}"))
}

/// The host's render pass: one RGBA8 attachment, cleared, left for a transfer read.
fn host_render_pass(host: &Context) -> vk::RenderPass {
    let attachments = [vk::AttachmentDescription::default()
        .format(FORMAT)
        .samples(vk::SampleCountFlags::TYPE_1)
        .load_op(vk::AttachmentLoadOp::CLEAR)
        .store_op(vk::AttachmentStoreOp::STORE)
        .stencil_load_op(vk::AttachmentLoadOp::DONT_CARE)
        .stencil_store_op(vk::AttachmentStoreOp::DONT_CARE)
        .initial_layout(vk::ImageLayout::UNDEFINED)
        .final_layout(vk::ImageLayout::TRANSFER_SRC_OPTIMAL)];
    let color = [vk::AttachmentReference::default()
        .attachment(0)
        .layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)];
    let subpasses = [vk::SubpassDescription::default()
        .pipeline_bind_point(vk::PipelineBindPoint::GRAPHICS)
        .color_attachments(&color)];
    let deps = [
        vk::SubpassDependency::default()
            .src_subpass(vk::SUBPASS_EXTERNAL)
            .dst_subpass(0)
            .src_stage_mask(vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT)
            .dst_stage_mask(vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT)
            .dst_access_mask(
                vk::AccessFlags::COLOR_ATTACHMENT_READ | vk::AccessFlags::COLOR_ATTACHMENT_WRITE,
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
        .dependencies(&deps);
    // SAFETY: valid device and create info.
    vkc(
        unsafe { host.device.create_render_pass(&info, None) },
        "vkCreateRenderPass",
    )
}

#[test]
fn renderer_in_a_host_render_pass_matches_offscreen() {
    let owner = context();
    let volume = smooth_u8([49, 41, 37]);
    let (tree, layout) = full_bricks(&volume, 9, 4096);
    let (cam, geo) = view(
        &volume,
        &tree,
        &layout,
        sparsevol::core::Orbit::default(),
        W as f32 / H as f32,
        80,
    );
    let tf = ramp_tf();
    let d0 = tf.unit_distance(volume.spacing());
    let volume = arc(volume);

    // Reference: the offscreen host in the same format.
    let mut desc = OffscreenDesc::new(W, H);
    desc.format = TargetFormat::Rgba8;
    let mut off = Offscreen::with_desc(&owner, &desc).expect("offscreen");
    off.load(&owner, volume.clone(), &tf, &tree.bricks, &layout)
        .expect("upload");
    off.draw(&owner, &geo, cam.view_projection(), [0.0; 3])
        .expect("draw");
    let want = off.read_image(&owner).expect("readback");
    off.destroy(&owner);

    // The "engine": borrowed handles, its own render pass, framebuffer, command buffer.
    let host = Context::from_host(HostHandles {
        entry: owner.entry.clone(),
        instance: owner.instance.clone(),
        physical_device: owner.physical_device,
        device: owner.device.clone(),
        queue_family: owner.queue_family,
        queue: owner.queue,
        allocator: owner.shared_allocator(),
        debug_utils: true,
    })
    .expect("host context");
    let render_pass = host_render_pass(&host);
    let target = Image::create(
        &host,
        &ImageDesc {
            name: "host target",
            image_type: vk::ImageType::TYPE_2D,
            format: FORMAT,
            extent: vk::Extent3D {
                width: W,
                height: H,
                depth: 1,
            },
            usage: vk::ImageUsageFlags::COLOR_ATTACHMENT | vk::ImageUsageFlags::TRANSFER_SRC,
        },
    )
    .expect("target");
    let views = [target.view];
    let fb_info = vk::FramebufferCreateInfo::default()
        .render_pass(render_pass)
        .attachments(&views)
        .width(W)
        .height(H)
        .layers(1);
    // SAFETY: valid device; the view matches the render pass's attachment.
    let framebuffer = vkc(
        unsafe { host.device.create_framebuffer(&fb_info, None) },
        "vkCreateFramebuffer",
    );
    let mut readback = Buffer::create(
        &host,
        &BufferDesc {
            name: "host readback",
            size: (W * H * 4) as u64,
            usage: vk::BufferUsageFlags::TRANSFER_DST,
            location: MemoryLocation::GpuToCpu,
        },
    )
    .expect("readback");
    let pool_info = vk::CommandPoolCreateInfo::default()
        .queue_family_index(host.queue_family)
        .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
    // SAFETY: valid device.
    let pool = vkc(
        unsafe { host.device.create_command_pool(&pool_info, None) },
        "vkCreateCommandPool",
    );
    let cb_info = vk::CommandBufferAllocateInfo::default()
        .command_pool(pool)
        .level(vk::CommandBufferLevel::PRIMARY)
        .command_buffer_count(1);
    // SAFETY: the pool is ours.
    let cb = vkc(
        unsafe { host.device.allocate_command_buffers(&cb_info) },
        "vkAllocateCommandBuffers",
    )[0];
    // SAFETY: valid device.
    let fence = vkc(
        unsafe {
            host.device
                .create_fence(&vk::FenceCreateInfo::default(), None)
        },
        "vkCreateFence",
    );
    let run = |record: &mut dyn FnMut(vk::CommandBuffer)| {
        // SAFETY: the command buffer is ours and idle (every run waits).
        unsafe {
            vkc(
                host.device
                    .reset_command_buffer(cb, vk::CommandBufferResetFlags::empty()),
                "reset",
            );
            vkc(
                host.device
                    .begin_command_buffer(cb, &vk::CommandBufferBeginInfo::default()),
                "begin",
            );
            record(cb);
            vkc(host.device.end_command_buffer(cb), "end");
            let cbs = [cb];
            vkc(
                host.device.queue_submit(
                    host.queue,
                    &[vk::SubmitInfo::default().command_buffers(&cbs)],
                    fence,
                ),
                "submit",
            );
            vkc(
                host.device.wait_for_fences(&[fence], true, u64::MAX),
                "wait",
            );
            vkc(host.device.reset_fences(&[fence]), "reset fence");
        }
    };

    let mut renderer = Renderer::new(
        &host,
        &RendererDesc {
            target: RenderTarget::RenderPass {
                render_pass,
                subpass: 0,
                samples: vk::SampleCountFlags::TYPE_1,
            },
            staging_bytes: 64 << 10,
        },
    )
    .expect("renderer");
    renderer
        .set_volume(&host, volume.clone(), &tree.bricks, &layout)
        .expect("volume");
    renderer.set_colormap(&host, &tf, d0).expect("colormap");
    renderer.set_geometry(&host, &geo).expect("geometry");
    // Uploads, chunk by chunk, as an engine would spread them over frames.
    let mut chunks = 0;
    while renderer.has_pending_uploads() {
        run(&mut |cb| {
            // SAFETY: outside a pass; the previous run completed.
            unsafe { renderer.record_uploads(&host, cb) }.expect("record uploads");
        });
        chunks += 1;
    }
    assert!(
        chunks > 1,
        "64 KiB staging should take several chunks, took {chunks}"
    );
    let area = vk::Rect2D {
        offset: vk::Offset2D { x: 0, y: 0 },
        extent: vk::Extent2D {
            width: W,
            height: H,
        },
    };
    run(&mut |cb| {
        // SAFETY: recording outside, then inside the host's pass; all handles alive.
        unsafe {
            renderer.record_uploads(&host, cb).expect("record uploads");
            let clear = [vk::ClearValue {
                color: vk::ClearColorValue {
                    float32: [0.0, 0.0, 0.0, 1.0],
                },
            }];
            let begin = vk::RenderPassBeginInfo::default()
                .render_pass(render_pass)
                .framebuffer(framebuffer)
                .render_area(area)
                .clear_values(&clear);
            host.device
                .cmd_begin_render_pass(cb, &begin, vk::SubpassContents::INLINE);
            renderer
                .record_draw(
                    &host,
                    cb,
                    &DrawView {
                        view_proj: cam.view_projection(),
                        area,
                    },
                )
                .expect("record draw");
            host.device.cmd_end_render_pass(cb);
            let region = vk::BufferImageCopy::default()
                .image_subresource(COLOR_LAYERS)
                .image_extent(target.extent);
            host.device.cmd_copy_image_to_buffer(
                cb,
                target.raw,
                vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                readback.raw,
                &[region],
            );
            let to_host = [vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(vk::AccessFlags::HOST_READ)];
            host.device.cmd_pipeline_barrier(
                cb,
                vk::PipelineStageFlags::TRANSFER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &to_host,
                &[],
                &[],
            );
        }
    });
    let timings = renderer.read_timings(&host).expect("timings");
    assert!(timings.draw_ms.is_some(), "{timings:?}");
    let got = readback.mapped_mut().expect("mapped").to_vec();
    let mut worst = 0;
    for (a, b) in got.iter().zip(want.as_raw()) {
        worst = worst.max((*a as i32 - *b as i32).abs());
    }
    assert!(
        worst <= 1,
        "host render pass vs offscreen: max difference {worst}/255"
    );
    assert!(want.pixels().any(|p| p.0[0] > 20), "the image is empty");

    renderer.destroy(&host);
    // The host's objects are still alive and usable after the renderer is gone.
    // SAFETY: ours, idle.
    unsafe {
        vkc(host.device.device_wait_idle(), "vkDeviceWaitIdle");
        host.device.destroy_fence(fence, None);
        host.device.destroy_command_pool(pool, None);
        host.device.destroy_framebuffer(framebuffer, None);
        host.device.destroy_render_pass(render_pass, None);
    }
    readback.destroy(&host);
    target.destroy(&host);
    host.destroy(); // destroys nothing
    finish(owner);
}
