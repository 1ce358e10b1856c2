//! The validation messenger works: a deliberate misuse is recorded in the log, so the
//! other GPU tests, which fail on any message, would notice theirs.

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
    let sampler = unsafe { ctx.device.create_sampler(&info, None) };
    if let Ok(s) = sampler {
        // SAFETY: ours, unused.
        unsafe { ctx.device.destroy_sampler(s, None) };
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
    ctx.destroy();
    let messages = log.messages();
    assert!(
        messages
            .iter()
            .any(|m| m.contains("leak") && m.contains("deliberately leaked")),
        "the leak went unnoticed: {messages:?}"
    );
}
