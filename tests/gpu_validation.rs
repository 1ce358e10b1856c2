//! The validation messenger works: a deliberate misuse, a leak at device destruction
//! and a synchronization hazard are each recorded in the log, so the other GPU tests,
//! which fail on any message, would notice theirs.

mod gpu_common;

use gpu_common::*;
use sparsevol::ash::vk;

#[test]
fn validation_messages_are_recorded() {
    let ctx = context();
    // Anisotropic filtering without enabling the samplerAnisotropy feature is invalid
    // (VUID-VkSamplerCreateInfo-anisotropyEnable-01070) but harmless to the driver.
    let info = vk::SamplerCreateInfo::default()
        .anisotropy_enable(true)
        .max_anisotropy(4.0);
    // SAFETY: valid device; the sampler is destroyed right after.
    let sampler = unsafe { ctx.device().create_sampler(&info, None) };
    if let Ok(s) = sampler {
        // SAFETY: ours, unused.
        unsafe { ctx.device().destroy_sampler(s, None) };
    }
    let messages = ctx.validation_log().take();
    assert!(
        messages.iter().any(|m| m.contains("anisotropy")),
        "the validation layer did not report the misuse: {messages:?}"
    );
    finish(ctx);
}

#[test]
fn leaks_are_reported_at_device_destruction() {
    use sparsevol::gpu::buffer::{Buffer, BufferDesc};
    let ctx = context();
    let buffer = Buffer::create(
        &ctx,
        &BufferDesc {
            name: "deliberately leaked",
            size: 256,
            usage: vk::BufferUsageFlags::VERTEX_BUFFER,
            location: sparsevol::gpu_allocator::MemoryLocation::CpuToGpu,
        },
    )
    .expect("buffer");
    std::mem::forget(buffer);
    let log = ctx.validation_log();
    // SAFETY: the leak is deliberate; the context reports it.
    unsafe { ctx.destroy() };
    let messages = log.messages();
    assert!(
        messages
            .iter()
            .any(|m| m.contains("leak") && m.contains("deliberately leaked")),
        "the leak went unnoticed: {messages:?}"
    );
}

#[test]
fn synchronization_validation_is_on() {
    use sparsevol::gpu::buffer::{Buffer, BufferDesc};
    let ctx = context();
    let make = |name| {
        Buffer::create(
            &ctx,
            &BufferDesc {
                name,
                size: 256,
                usage: vk::BufferUsageFlags::TRANSFER_DST | vk::BufferUsageFlags::TRANSFER_SRC,
                location: sparsevol::gpu_allocator::MemoryLocation::GpuOnly,
            },
        )
        .expect("buffer")
    };
    let (a, b) = (make("hazard src"), make("hazard dst"));
    let d = &ctx.device();
    // SAFETY: valid handles; the command buffer is only recorded, never submitted.
    unsafe {
        let info = vk::CommandPoolCreateInfo::default().queue_family_index(ctx.queue_family());
        let pool = d.create_command_pool(&info, None).expect("pool");
        let info = vk::CommandBufferAllocateInfo::default()
            .command_pool(pool)
            .command_buffer_count(1);
        let cb = d.allocate_command_buffers(&info).expect("command buffer")[0];
        d.begin_command_buffer(cb, &vk::CommandBufferBeginInfo::default())
            .expect("begin");
        // Two copies into the same bytes with no barrier between: write after write.
        let region = [vk::BufferCopy::default().size(256)];
        d.cmd_copy_buffer(cb, a.raw, b.raw, &region);
        d.cmd_copy_buffer(cb, a.raw, b.raw, &region);
        d.end_command_buffer(cb).expect("end");
        d.destroy_command_pool(pool, None);
    }
    a.destroy(&ctx);
    b.destroy(&ctx);
    let messages = ctx.validation_log().take();
    assert!(
        messages
            .iter()
            .any(|m| m.contains("SYNC-HAZARD-WRITE-AFTER-WRITE")),
        "synchronization validation did not report the hazard: {messages:?}"
    );
    finish(ctx);
}
