//! Embedding: a host engine lends its instance, device, queue and allocator; the
//! renderer is built against the host's render pass and records into the host's
//! command buffers, two frames in flight. The results equal the offscreen path's, the host's objects survive
//! the renderer's destruction, and validation stays silent.

mod gpu_common;

use gpu_common::*;
use sparsevol::ash::vk;
use sparsevol::core::Blend;
use sparsevol::gpu::buffer::{Buffer, BufferDesc};
use sparsevol::gpu::image::{COLOR_LAYERS, Image, ImageDesc};
use sparsevol::gpu::{
    Context, DrawView, HostHandles, Offscreen, OffscreenDesc, RenderTarget, Renderer, RendererDesc,
    StreamDesc, SubmitSignal, TargetFormat,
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
            // The previous frame's clear/blend and its copy-out read.
            .src_stage_mask(
                vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT | vk::PipelineStageFlags::TRANSFER,
            )
            .src_access_mask(vk::AccessFlags::COLOR_ATTACHMENT_WRITE)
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
        unsafe { host.device().create_render_pass(&info, None) },
        "vkCreateRenderPass",
    )
}

#[test]
fn renderer_in_a_host_render_pass_matches_offscreen() {
    host_pass_matches_offscreen(Blend::Composite);
}

/// MIP through the embedding API: `record_values` outside the host's render pass,
/// `record_draw` (the resolve) inside it; equal to the offscreen host's MIP.
#[test]
fn mip_in_a_host_render_pass_matches_offscreen() {
    host_pass_matches_offscreen(Blend::Mip);
}

/// A projection cannot be depth-tested: refused at creation, nothing leaked.
#[test]
fn mip_into_a_depth_target_is_refused_without_leaks() {
    let ctx = context();
    let desc = RendererDesc {
        target: RenderTarget::Dynamic {
            color_format: FORMAT,
            depth_format: Some(vk::Format::D32_SFLOAT),
            samples: vk::SampleCountFlags::TYPE_1,
        },
        stream: StreamDesc::default(),
        frames_in_flight: 1,
        blend: Blend::Mip,
    };
    match Renderer::new(&ctx, &desc) {
        Ok(r) => {
            // SAFETY: nothing was submitted.
            unsafe { r.destroy(&ctx) };
            panic!("MIP with a depth target was accepted");
        }
        Err(e) => assert!(e.to_string().contains("depth"), "{e}"),
    }
    finish(ctx);
}

fn host_pass_matches_offscreen(blend: Blend) {
    let owner = context();
    let volume = smooth_u8([49, 41, 37]);
    let (tree, layout) = full_bricks(&volume, 9, 4096);
    let aspect = W as f32 / H as f32;
    let orbits = [
        sparsevol::core::Orbit::default(),
        sparsevol::core::Orbit {
            azimuth_deg: 80.0,
            elevation_deg: -30.0,
            distance: 1.3,
        },
    ];
    let views: Vec<_> = orbits
        .iter()
        .map(|o| view(&volume, &tree, &layout, *o, aspect, 80))
        .collect();
    let tf = ramp_tf();
    let d0 = tf.unit_distance(volume.spacing());
    let volume = arc(volume);

    // References: the offscreen host in the same format.
    let mut desc = OffscreenDesc::new(W, H);
    desc.format = TargetFormat::Rgba8;
    desc.blend = blend;
    let mut off = Offscreen::with_desc(&owner, &desc).expect("offscreen");
    off.load(&owner, volume.clone(), &tf, &tree.bricks, &layout)
        .expect("upload");
    let want: Vec<_> = views
        .iter()
        .map(|(cam, geo)| {
            off.draw(&owner, geo, cam.view_projection(), [0.0; 3])
                .expect("draw");
            off.read_image(&owner).expect("readback")
        })
        .collect();
    off.destroy(&owner);

    // The "engine": borrowed handles, its own render pass, framebuffer, command buffers.
    // SAFETY: the owner's handles belong together, have the features, and outlive `host`.
    let host = unsafe {
        Context::from_host(HostHandles {
            entry: owner.entry().clone(),
            instance: owner.instance().clone(),
            physical_device: owner.physical_device(),
            device: owner.device().clone(),
            queue_family: owner.queue_family(),
            queue: owner.queue(),
            allocator: owner.shared_allocator(),
            debug_utils: true,
        })
    }
    .expect("host context");
    let d = host.device();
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
    let attachments = [target.view];
    let fb_info = vk::FramebufferCreateInfo::default()
        .render_pass(render_pass)
        .attachments(&attachments)
        .width(W)
        .height(H)
        .layers(1);
    // SAFETY: valid device; the view matches the render pass's attachment.
    let framebuffer = vkc(
        unsafe { d.create_framebuffer(&fb_info, None) },
        "vkCreateFramebuffer",
    );
    let mut readbacks: Vec<Buffer> = (0..2)
        .map(|i| {
            Buffer::create(
                &host,
                &BufferDesc {
                    name: &format!("host readback {i}"),
                    size: (W * H * 4) as u64,
                    usage: vk::BufferUsageFlags::TRANSFER_DST,
                    location: MemoryLocation::GpuToCpu,
                },
            )
            .expect("readback")
        })
        .collect();
    let pool_info = vk::CommandPoolCreateInfo::default()
        .queue_family_index(host.queue_family())
        .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
    // SAFETY: valid device.
    let pool = vkc(
        unsafe { d.create_command_pool(&pool_info, None) },
        "vkCreateCommandPool",
    );
    let cb_info = vk::CommandBufferAllocateInfo::default()
        .command_pool(pool)
        .level(vk::CommandBufferLevel::PRIMARY)
        .command_buffer_count(2);
    // SAFETY: the pool is ours.
    let cbs = vkc(
        unsafe { d.allocate_command_buffers(&cb_info) },
        "vkAllocateCommandBuffers",
    );
    let fences: Vec<vk::Fence> = (0..2)
        .map(|_| {
            // SAFETY: valid device.
            vkc(
                unsafe { d.create_fence(&vk::FenceCreateInfo::default(), None) },
                "vkCreateFence",
            )
        })
        .collect();
    let begin = |i: usize| {
        // SAFETY: the command buffer is ours and idle.
        unsafe {
            vkc(
                d.reset_command_buffer(cbs[i], vk::CommandBufferResetFlags::empty()),
                "vkResetCommandBuffer",
            );
            vkc(
                d.begin_command_buffer(cbs[i], &vk::CommandBufferBeginInfo::default()),
                "vkBeginCommandBuffer",
            );
        }
        cbs[i]
    };
    // Every submission carrying renderer commands signals the renderer's timeline.
    let submit = |i: usize, signal: SubmitSignal| {
        let one = [vk::CommandBufferSubmitInfo::default().command_buffer(cbs[i])];
        let signals = [signal.submit_info()];
        // SAFETY: recorded; the fence is unsignalled; the timeline value is new.
        unsafe {
            vkc(d.end_command_buffer(cbs[i]), "vkEndCommandBuffer");
            vkc(
                d.queue_submit2(
                    host.queue(),
                    &[vk::SubmitInfo2::default()
                        .command_buffer_infos(&one)
                        .signal_semaphore_infos(&signals)],
                    fences[i],
                ),
                "vkQueueSubmit2",
            );
        }
    };
    let wait = |i: usize| {
        // SAFETY: the fence belongs to a submission.
        unsafe {
            vkc(
                d.wait_for_fences(&[fences[i]], true, u64::MAX),
                "vkWaitForFences",
            );
            vkc(d.reset_fences(&[fences[i]]), "vkResetFences");
        }
    };

    let mut renderer = Renderer::new(
        &host,
        &RendererDesc {
            target: RenderTarget::RenderPass {
                render_pass,
                subpass: 0,
                samples: vk::SampleCountFlags::TYPE_1,
                depth: false,
            },
            stream: StreamDesc {
                chunk_bytes: 64 << 10,
                chunk_count: 2,
                parallel_gather: true,
            },
            frames_in_flight: 2,
            blend,
        },
    )
    .expect("renderer");
    renderer
        .set_volume(&host, volume.clone(), &tree.bricks, &layout)
        .expect("volume");
    renderer.set_colormap(&host, &tf, d0).expect("colormap");
    renderer.set_geometry(&host, &views[0].1).expect("geometry");
    // Uploads chunk by chunk, as an engine would spread them over frames.
    let mut chunks = 0;
    while renderer.has_pending_uploads() {
        let cb = begin(0);
        // SAFETY: outside a pass; the previous chunk completed.
        unsafe { renderer.record_uploads(&host, cb) }.expect("record uploads");
        submit(0, renderer.end_submission());
        wait(0);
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
    if blend.is_projection() {
        // The contract: a projection's record_draw without record_values earlier in the
        // same submission is an error, and records nothing into the host's pass.
        let cb = begin(0);
        let clear = [vk::ClearValue {
            color: vk::ClearColorValue {
                float32: [0.0, 0.0, 0.0, 1.0],
            },
        }];
        let rp_begin = vk::RenderPassBeginInfo::default()
            .render_pass(render_pass)
            .framebuffer(framebuffer)
            .render_area(area)
            .clear_values(&clear);
        let view = DrawView {
            view_proj: views[0].0.view_projection(),
            area,
        };
        // SAFETY: recording inside the host's pass; all handles alive.
        let e = unsafe {
            d.cmd_begin_render_pass(cb, &rp_begin, vk::SubpassContents::INLINE);
            let e = renderer.record_draw(&host, cb, &view);
            d.cmd_end_render_pass(cb);
            e
        };
        let msg = e
            .expect_err("record_draw without record_values")
            .to_string();
        assert!(msg.contains("record_values"), "{msg}");
        submit(0, renderer.end_submission());
        wait(0);
    }
    // Two frames in flight: frame 1's geometry is written while frame 0 may still run.
    let mut slots = Vec::new();
    for (i, (cam, geo)) in views.iter().enumerate() {
        if i > 0 {
            renderer.set_geometry(&host, geo).expect("geometry");
        }
        slots.push(renderer.current_slot());
        let cb = begin(i);
        // SAFETY: recording outside, then inside the host's pass; all handles alive.
        unsafe {
            renderer.record_uploads(&host, cb).expect("record uploads");
            let view = DrawView {
                view_proj: cam.view_projection(),
                area,
            };
            if blend.is_projection() {
                // The slices into the renderer's value target, before the host's pass.
                renderer
                    .record_values(&host, cb, &view)
                    .expect("record values");
            }
            let clear = [vk::ClearValue {
                color: vk::ClearColorValue {
                    float32: [0.0, 0.0, 0.0, 1.0],
                },
            }];
            let rp_begin = vk::RenderPassBeginInfo::default()
                .render_pass(render_pass)
                .framebuffer(framebuffer)
                .render_area(area)
                .clear_values(&clear);
            d.cmd_begin_render_pass(cb, &rp_begin, vk::SubpassContents::INLINE);
            renderer.record_draw(&host, cb, &view).expect("record draw");
            d.cmd_end_render_pass(cb);
            let region = vk::BufferImageCopy::default()
                .image_subresource(COLOR_LAYERS)
                .image_extent(target.extent);
            d.cmd_copy_image_to_buffer(
                cb,
                target.raw,
                vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                readbacks[i].raw,
                &[region],
            );
            let to_host = [vk::MemoryBarrier::default()
                .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
                .dst_access_mask(vk::AccessFlags::HOST_READ)];
            d.cmd_pipeline_barrier(
                cb,
                vk::PipelineStageFlags::TRANSFER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &to_host,
                &[],
                &[],
            );
        }
        submit(i, renderer.end_submission());
    }
    assert_ne!(slots[0], slots[1], "frames in flight share a slot");
    for (i, want) in want.iter().enumerate() {
        wait(i);
        let timings = renderer
            .read_slot_timings(&host, slots[i])
            .expect("timings");
        assert!(timings.draw_ms.is_some(), "{timings:?}");
        let got = readbacks[i].mapped_mut().expect("mapped").to_vec();
        let mut worst = 0;
        for (a, b) in got.iter().zip(want.as_raw()) {
            worst = worst.max((*a as i32 - *b as i32).abs());
        }
        assert!(
            worst <= 1,
            "frame {i}: host render pass vs offscreen: max difference {worst}/255"
        );
        assert!(want.pixels().any(|p| p.0[0] > 20), "frame {i} is empty");
    }
    assert_ne!(want[0], want[1], "the two views should differ");

    // SAFETY: every submission was waited for.
    unsafe { renderer.destroy(&host) };
    // The host's objects are still alive and usable after the renderer is gone.
    // SAFETY: ours, idle.
    unsafe {
        vkc(d.device_wait_idle(), "vkDeviceWaitIdle");
        for f in &fences {
            d.destroy_fence(*f, None);
        }
        d.destroy_command_pool(pool, None);
        d.destroy_framebuffer(framebuffer, None);
        d.destroy_render_pass(render_pass, None);
    }
    for b in readbacks {
        b.destroy(&host);
    }
    target.destroy(&host);
    // SAFETY: a host context destroys nothing.
    unsafe { host.destroy() };
    finish(owner);
}

/// A host render pass with a colour and a read-only-tested depth attachment: the
/// renderer's pipeline builds against it (depth test on, writes off), validation-clean.
#[test]
fn renderer_builds_against_a_render_pass_with_depth() {
    let ctx = context();
    let attachments = [
        vk::AttachmentDescription::default()
            .format(FORMAT)
            .samples(vk::SampleCountFlags::TYPE_1)
            .load_op(vk::AttachmentLoadOp::CLEAR)
            .store_op(vk::AttachmentStoreOp::STORE)
            .initial_layout(vk::ImageLayout::UNDEFINED)
            .final_layout(vk::ImageLayout::TRANSFER_SRC_OPTIMAL),
        vk::AttachmentDescription::default()
            .format(vk::Format::D32_SFLOAT)
            .samples(vk::SampleCountFlags::TYPE_1)
            .load_op(vk::AttachmentLoadOp::CLEAR)
            .store_op(vk::AttachmentStoreOp::DONT_CARE)
            .initial_layout(vk::ImageLayout::UNDEFINED)
            .final_layout(vk::ImageLayout::DEPTH_STENCIL_ATTACHMENT_OPTIMAL),
    ];
    let color = [vk::AttachmentReference::default()
        .attachment(0)
        .layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)];
    let depth = vk::AttachmentReference::default()
        .attachment(1)
        .layout(vk::ImageLayout::DEPTH_STENCIL_ATTACHMENT_OPTIMAL);
    let subpasses = [vk::SubpassDescription::default()
        .pipeline_bind_point(vk::PipelineBindPoint::GRAPHICS)
        .color_attachments(&color)
        .depth_stencil_attachment(&depth)];
    let info = vk::RenderPassCreateInfo::default()
        .attachments(&attachments)
        .subpasses(&subpasses);
    // SAFETY: valid device and create info.
    let render_pass = vkc(
        unsafe { ctx.device().create_render_pass(&info, None) },
        "vkCreateRenderPass",
    );
    let renderer = Renderer::new(
        &ctx,
        &RendererDesc {
            target: RenderTarget::RenderPass {
                render_pass,
                subpass: 0,
                samples: vk::SampleCountFlags::TYPE_1,
                depth: true,
            },
            stream: StreamDesc::default(),
            frames_in_flight: 2,
            blend: Default::default(),
        },
    )
    .expect("renderer against a colour + depth render pass");
    // SAFETY: nothing was submitted.
    unsafe {
        renderer.destroy(&ctx);
        ctx.device().destroy_render_pass(render_pass, None);
    }
    finish(ctx);
}
