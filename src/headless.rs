//! Headless stills on top of the GPU layer: one call from a prepared scene to an RGBA8
//! image, and PNG files. Kept out of [`crate::gpu`], which only records and submits.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use crate::core::shade::{NormalMatrix, Shading};
use crate::core::{AtlasLayout, Blend, Brick, SliceGeometry, TransferFunction, Volume};
use crate::gpu::offscreen::{FrameReport, Offscreen, UploadReport};
use crate::gpu::{Context, Result};

/// Writes `image` as PNG, atomically (a temporary file renamed on success, so a failed
/// write leaves the previous file): [`crate::core::output::save_png`].
pub fn save_png(image: &image::RgbaImage, path: &Path) -> Result<()> {
    Ok(crate::core::output::save_png(image, path)?)
}

/// Timings of [`render_to_image`].
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Timings {
    pub upload: UploadReport,
    pub frame: FrameReport,
    /// Readback wall time, ms.
    pub readback_ms: f64,
}

/// Everything one still image needs.
#[derive(Clone, Copy, Debug)]
pub struct StillDesc<'a> {
    pub volume: &'a Arc<Volume>,
    pub tf: &'a TransferFunction,
    pub bricks: &'a [Brick],
    pub layout: &'a AtlasLayout,
    /// Slice polygons ([`crate::core::frame::slice_frame`]).
    pub geometry: &'a SliceGeometry,
    /// World → clip ([`crate::core::Camera::view_projection`]).
    pub view_proj: glam::Mat4,
    pub width: u32,
    pub height: u32,
    /// Opaque background RGB in 0..1.
    pub background: [f32; 3],
    /// Composite or a projection (MIP / minIP).
    pub blend: Blend,
    /// Headlight shading (composite only) and `normal_from_voxel`
    /// ([`crate::gpu::Renderer::set_shading`]); the layout needs a ghost margin of 1.
    pub shading: Option<(Shading, NormalMatrix)>,
}

/// Uploads, draws once, reads back, cleans up (also on errors).
pub fn render_to_image(ctx: &Context, d: &StillDesc<'_>) -> Result<(image::RgbaImage, Timings)> {
    let mut off = Offscreen::with_blend(ctx, d.width, d.height, d.blend)?;
    let result = (|| {
        off.renderer_mut().set_shading(d.shading)?;
        let (_, upload) = off.load(ctx, d.volume.clone(), d.tf, d.bricks, d.layout)?;
        let frame = off.draw(ctx, d.geometry, d.view_proj, d.background)?;
        let t = Instant::now();
        let img = off.read_image(ctx)?;
        Ok((
            img,
            Timings {
                upload,
                frame,
                readback_ms: t.elapsed().as_secs_f64() * 1e3,
            },
        ))
    })();
    off.destroy(ctx);
    result
}
