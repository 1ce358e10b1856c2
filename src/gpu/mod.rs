//! The Vulkan side: context, memory, atlas uploads, the slice pipeline, the embeddable
//! renderer and an offscreen host. Built on `ash` 0.38 and `gpu-allocator` 0.28.
//!
//! Layers, bottom up: [`context`] (instance/device/queue/allocator, owned or a host's),
//! [`memory`], [`buffer`], [`image`] (a `…Desc`, a struct, one create function, an
//! explicit `destroy`), [`barrier`] (named sync2 transitions), [`timeline`] (the
//! semaphore every submission signals), [`release`] (deferred destruction),
//! [`atlas`] (atlas images and the placement table), [`stream`] (the staging ring),
//! [`pipeline`] and [`slices`] (drawing), [`renderer`] (the embeddable API composing
//! them: `record_uploads` / `record_draw`) and [`offscreen`] (the first host: a target,
//! a command buffer ring, readback). PNG files and one-shot stills: [`crate::headless`].
//!
//! A still image, headless:
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use std::sync::Arc;
//! use sparsevol::core::bricking::{prepare, BrickingOptions};
//! use sparsevol::core::pyramid::{Pyramid, PyramidOptions};
//! use sparsevol::core::frame::{slice_frame, FrameScene, Slicing};
//! use sparsevol::core::{datasets, Camera, Orbit};
//! use sparsevol::gpu::{Context, ContextDesc, Offscreen, Validation};
//!
//! let ctx = Context::new(&ContextDesc {
//!     app_name: "sparsevol".into(),
//!     device_filter: None, // `--device NAME`
//!     validation: Validation::IfAvailable,
//! })?;
//! let volume = datasets::generate("molecule", 0.5, 1, &|_, _| {})?;
//! let tf = datasets::default_colormap("molecule", &volume)?;
//! let pyramid = Pyramid::build(&volume, PyramidOptions::default(), &|_, _| {})?;
//! let mut opts = BrickingOptions::default();
//! opts.pack.texel_bytes = volume.voxel_type().texel_size() as u32;
//! opts.pack.max_extent = ctx.properties().limits.max_image_dimension3_d;
//! let prepared = prepare(&volume, &pyramid, &tf, &opts)?;
//! let volume = Arc::new(volume);
//!
//! let (w, h) = (764, 793);
//! let mut off = Offscreen::new(&ctx, w, h)?;
//! let (_, upload) = off.load(&ctx, volume.clone(), &tf, &prepared.tree.bricks, &prepared.layout)?;
//! // Per frame (`--frames N`: repeat with another camera; nothing is uploaded again).
//! let bounds = volume.world_bounds();
//! let cam = Camera::orbit(bounds, Orbit::default(), w as f32 / h as f32);
//! let scene = FrameScene {
//!     tree: &prepared.tree,
//!     layout: &prepared.layout,
//!     world_from_voxel: volume.world_from_voxel(),
//!     bounds,
//!     drawable: None,
//! };
//! let geo = slice_frame(&scene, &cam, Slicing::Count(1200));
//! let frame = off.draw(&ctx, &geo, cam.view_projection(), [0.0; 3])?;
//! let image = off.read_image(&ctx)?;
//! sparsevol::headless::save_png(&image, "molecule.png".as_ref())?;
//! println!("{} bytes at {:.0} MB/s, draw {:.1} ms", upload.bytes, upload.wall_mb_per_s(), frame.draw_gpu_ms);
//! off.destroy(&ctx);
//! // SAFETY: everything made with the context is destroyed.
//! unsafe { ctx.destroy() };
//! # Ok(())
//! # }
//! ```

pub mod atlas;
pub mod barrier;
pub mod buffer;
pub mod context;
pub mod error;
pub mod host;
pub mod image;
pub mod memory;
pub mod offscreen;
pub mod pipeline;
pub mod projection;
pub mod release;
pub mod renderer;
pub mod slices;
pub mod stream;
pub mod timeline;

pub use atlas::LayoutChange;
pub use context::{
    Context, ContextDesc, HostHandles, REQUIRED_API_VERSION, REQUIRED_DEVICE_EXTENSIONS,
    RequiredFeatures, Validation, ValidationLog, required_device_features,
};
pub use error::{Error, Result};
pub use offscreen::{FrameReport, Offscreen, OffscreenDesc, TargetFormat, UploadReport};
pub use pipeline::RenderTarget;
pub use renderer::{DrawView, GpuTimings, Renderer, RendererDesc, SubmitSignal};
pub use stream::StreamDesc;
