//! `sparsevol view`: an interactive window built on the public embedding API, the way
//! an engine would host the renderer.
//!
//! - [`host`]: the viewer's own instance/device with the window system's surface
//!   extensions, validation messenger and allocator;
//! - [`swapchain`]: surface formats, present modes, recreation on resize / minimise /
//!   out-of-date;
//! - [`scene`]: the only caller of `sparsevol::gpu` (a host `Context`, the `Renderer`,
//!   the scene target that screenshots read);
//! - [`camera`]: orbit / pan / zoom / named views in `--camera`'s convention, and the
//!   interaction level of detail;
//! - [`rebrick`]: relevance, clustering and packing on a worker thread, edits coalesced;
//! - [`panel`]: the egui panel (presets, opacity handles over a log histogram, ...);
//! - [`script`] and [`report`]: `--script FILE` and `--report FILE.json`;
//! - `app`: the winit event loop and the frame loop that ties them together.

mod app;
pub mod camera;
pub mod error;
pub mod host;
pub mod panel;
pub mod rebrick;
pub mod report;
pub mod scene;
pub mod script;
pub mod swapchain;

use std::path::Path;
use std::sync::Arc;

use crate::core::bricking::BrickingOptions;
use crate::core::io::colormap::{OpacityRamp, load_colormap};
use crate::core::pyramid::{Pyramid, PyramidOptions};
use crate::core::volume::VoxelType;
use crate::core::{Orbit, TransferFunction, Volume};

pub use error::{Result, ViewerError};
pub use report::Report;
pub use swapchain::PresentMode;

/// Everything `sparsevol view` needs.
pub struct ViewerDesc {
    /// Shown in the title.
    pub name: String,
    /// The volume in memory, or a chunked source's volume before any chunk is read
    /// (dims, range, affine), with `chunked` set.
    pub volume: Arc<Volume>,
    /// A chunked source read lazily: every colormap reads the chunks it needs.
    pub chunked: Option<rebrick::ChunkedInput>,
    /// The colormap to start with (`--tf`/`--opacity` resolved by the caller).
    pub tf: TransferFunction,
    /// The `--tf` it came from (`None`: the data set's own or the default ramp).
    pub tf_spec: Option<String>,
    pub opacity: Option<OpacityRamp>,
    pub options: BrickingOptions,
    pub pyramid: PyramidOptions,
    pub orbit: Orbit,
    /// The orbit's frame (`--view`, `--view-up`).
    pub frame: crate::core::ViewFrame,
    pub slices: u32,
    pub background: [f32; 3],
    /// Initial window inner size.
    pub size: (u32, u32),
    pub present_mode: PresentMode,
    /// Khronos validation on; any message fails the session.
    pub validation: bool,
    /// Substring of the device name.
    pub device: Option<String>,
    /// A parsed `--script`: its file name and lines. The window closes when it ends.
    pub script: Option<(String, Vec<script::Line>)>,
    pub frames_in_flight: u32,
    /// The blend mode at start (the panel and the `B` key switch it).
    pub blend: crate::core::Blend,
}

/// Reads and parses a script file (all of it, before any window opens).
pub fn load_script(path: &Path) -> Result<(String, Vec<script::Line>)> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ViewerError::Io {
        path: file.clone(),
        source,
    })?;
    let lines = script::parse(&text).map_err(|(line, message)| ViewerError::Script {
        file: file.clone(),
        line,
        message,
    })?;
    Ok((file, lines))
}

/// Fails with [`ViewerError::NoDisplay`] where no display server is named (Linux and
/// the BSDs; elsewhere the window system always has one).
pub fn check_display() -> Result<()> {
    if cfg!(all(unix, not(target_os = "macos"))) {
        let set = |k: &str| std::env::var_os(k).is_some_and(|v| !v.is_empty());
        if !set("DISPLAY") && !set("WAYLAND_DISPLAY") {
            return Err(ViewerError::NoDisplay);
        }
    }
    Ok(())
}

/// The colormap for the panel state, as `--tf`/`--opacity` would give it: a preset or
/// file with the opacity window, `grays` when only a window is set, else the start map.
fn resolve_tf(
    desc: &ViewerDesc,
    volume: &Volume,
    state: &panel::PanelState,
) -> crate::core::Result<TransferFunction> {
    let entries = match volume.voxel_type() {
        VoxelType::U8 => 256,
        _ => crate::core::transfer::DEFAULT_ENTRIES,
    };
    let ramp = state
        .opacity
        .map(|[lo, hi, max]| OpacityRamp { lo, hi, max });
    match (&state.tf, ramp) {
        (None, None) => Ok(desc.tf.clone()),
        (spec, ramp) => {
            let spec = spec.as_deref().unwrap_or("grays");
            Ok(load_colormap(spec, volume.range(), entries, ramp)?.0)
        }
    }
}

/// Opens the window and runs until it is closed or the script ends. Builds the
/// min/max pyramid first (once; a chunked source's per colormap, on the re-bricking
/// worker). With validation on, the returned report's `validation_messages` must be
/// empty for the session to count as clean.
pub fn run(mut desc: ViewerDesc) -> Result<Report> {
    check_display()?;
    let event_loop = winit::event_loop::EventLoop::new()
        .map_err(|e| ViewerError::Window(format!("cannot open the display: {e}")))?;
    let volume = desc.volume.clone();
    let what = match desc.chunked.take() {
        Some(input) => rebrick::Bricked::Chunked(input),
        None => rebrick::Bricked::InMemory {
            pyramid: Arc::new(Pyramid::build(&volume, desc.pyramid, &|_, _| {})?),
            volume: volume.clone(),
        },
    };
    let mut app = app::App::new(desc, volume, what);
    let ran = event_loop.run_app(&mut app);
    let mut report = app.report();
    report.validation_messages = app.shutdown();
    if let Some(e) = app.error.take() {
        return Err(e);
    }
    ran.map_err(|e| ViewerError::Window(format!("event loop: {e}")))?;
    Ok(report)
}
