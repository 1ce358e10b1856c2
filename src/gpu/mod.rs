//! The Vulkan side: context, memory, atlas uploads, the slice pipeline, the embeddable
//! renderer and an offscreen host. Built on `ash` 0.38 and `gpu-allocator` 0.28.

pub mod barrier;
pub mod buffer;
pub mod context;
pub mod error;
pub mod image;
pub mod memory;
pub mod offscreen;
pub mod pipeline;
pub mod renderer;
pub mod upload;

pub use context::{Context, ContextDesc, HostHandles, Validation, ValidationLog};
pub use error::{Error, Result};
pub use offscreen::{
    FrameReport, Offscreen, OffscreenDesc, TargetFormat, Timings, UploadReport, render_to_image,
    save_png,
};
pub use pipeline::RenderTarget;
pub use renderer::{DrawView, GpuTimings, LayoutChange, Renderer, RendererDesc};
