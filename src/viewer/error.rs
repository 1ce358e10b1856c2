//! The viewer's error type: what can go wrong between the display server, the window
//! system integration, the renderer and a script.

use ash::vk;

/// Why the viewer stopped.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    /// No display server to open a window on.
    #[error(
        "no display: neither DISPLAY nor WAYLAND_DISPLAY is set (run under `xvfb-run -a sparsevol view ...` on a machine without a screen, or use `sparsevol render` for a headless PNG)"
    )]
    NoDisplay,
    /// The windowing system refused (event loop, window, display handle).
    #[error("window system: {0}")]
    Window(String),
    /// A Vulkan call of the viewer's own (instance, surface, swapchain, frame loop).
    #[error("{call} failed: {result}")]
    Vulkan {
        call: &'static str,
        result: vk::Result,
    },
    /// The device or loader cannot do what the viewer needs.
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// The renderer (the embedding API).
    #[error(transparent)]
    Gpu(#[from] crate::gpu::Error),
    /// The CPU side (bricking, colormaps).
    #[error(transparent)]
    Core(#[from] crate::core::Error),
    /// The egui renderer.
    #[error("egui renderer: {0}")]
    Egui(String),
    /// A script line that cannot be parsed or carried out.
    #[error("script {file}:{line}: {message}")]
    Script {
        file: String,
        line: usize,
        message: String,
    },
    /// Reading a script or writing a report / screenshot.
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// Validation messages were recorded while validation was on.
    #[error("{0} validation messages (first: {1})")]
    Validation(usize, String),
}

/// The viewer's result.
pub type Result<T> = std::result::Result<T, ViewerError>;

/// Maps a `vk::Result` with the call's name.
pub(crate) trait VkExt<T> {
    fn vk(self, call: &'static str) -> Result<T>;
}

impl<T> VkExt<T> for std::result::Result<T, vk::Result> {
    fn vk(self, call: &'static str) -> Result<T> {
        self.map_err(|result| ViewerError::Vulkan { call, result })
    }
}
