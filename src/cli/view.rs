//! `sparsevol view`: the interactive window (feature `viewer`). Thin: flags → a
//! [`ViewerDesc`], the library's viewer runs it, the report goes to `--report`.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context as _, Result, bail};
use clap::Args;

use sparsevol::core::Orbit;
use sparsevol::core::io::colormap::OpacityRamp;
use sparsevol::viewer::{self, PresentMode, ViewerDesc};

use super::prepare::BrickingArgs;
use super::render::{parse_background, parse_size};
use super::source::{SourceArgs, TfArgs};

#[derive(Args, Debug)]
pub struct ViewArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    #[command(flatten)]
    pub tf: TfArgs,
    #[command(flatten)]
    pub bricking: BrickingArgs,
    /// Window inner size WxH.
    #[arg(long, default_value = "764x793", value_parser = super::args::size, value_name = super::args::SIZE_TEXT)]
    pub size: String,
    /// View-aligned slices through the volume's depth (a quarter while dragging).
    #[arg(long, default_value_t = 1200, value_parser = super::args::slices, value_name = super::args::SLICES.text)]
    pub slices: u32,
    /// Start camera: azimuth, elevation (degrees), distance (bounds diagonals); default
    /// 30,20,1.6, or 0,0,1.6 with --view (straight from that side).
    #[arg(long, allow_hyphen_values = true, value_parser = super::args::camera, value_name = super::args::CAMERA_TEXT)]
    pub camera: Option<String>,
    /// The world direction shown as up; the orbit turns about it (default +y).
    #[arg(long = "view-up", allow_hyphen_values = true, conflicts_with = "view", value_parser = super::args::view_up, value_name = super::args::VIEW_UP_TEXT)]
    pub view_up: Option<String>,
    /// Look from this side of a volume in a named anatomical space (NIfTI sform/qform,
    /// NRRD `space`, MetaImage); up is superior (anterior for superior/inferior).
    #[arg(long, value_parser = super::args::view, value_name = super::args::VIEW_TEXT)]
    pub view: Option<String>,
    /// How samples along a ray become a pixel (as `render --blend`); the panel and the
    /// B key switch it live.
    #[arg(long, value_enum, default_value_t = super::args::BlendArg::Composite)]
    pub blend: super::args::BlendArg,
    /// Background colour R,G,B in 0..1.
    #[arg(long, default_value = "0,0,0", value_parser = super::args::background, value_name = super::args::RGB_TEXT)]
    pub background: String,
    /// Presentation: fifo (vsync), mailbox or immediate (fall back to fifo).
    #[arg(long = "present-mode", default_value = "fifo")]
    pub present_mode: String,
    /// Frames the CPU may record ahead of the GPU.
    #[arg(long = "frames-in-flight", default_value_t = 2)]
    pub frames_in_flight: u32,
    /// Vulkan device: a substring of its name.
    #[arg(long)]
    pub device: Option<String>,
    /// Khronos validation layer on; any message makes the command fail.
    #[arg(long)]
    pub validation: bool,
    /// Replay a script (one command a line; see the README); the window closes at its end.
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Write what happened (frame times, edit latencies, screenshots) as JSON.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

pub fn run(args: ViewArgs) -> Result<()> {
    let size = parse_size(&args.size)?;
    anyhow::ensure!(args.slices > 0, "--slices must be at least 1");
    anyhow::ensure!(
        (1..=4).contains(&args.frames_in_flight),
        "--frames-in-flight must lie in 1..=4"
    );
    let present_mode = PresentMode::parse(&args.present_mode).with_context(|| {
        format!(
            "--present-mode `{}`: expected fifo, mailbox or immediate",
            args.present_mode
        )
    })?;
    let orbit = Orbit::parse(super::args::camera_or_default(
        args.camera.as_deref(),
        args.view.is_some(),
    ))?;
    let background = parse_background(&args.background)?;
    // Script errors and a missing display are reported before any data is loaded.
    let script = args
        .script
        .as_deref()
        .map(viewer::load_script)
        .transpose()?;
    viewer::check_display()?;
    // A chunked source (OME-Zarr, sparse-tubes) is read as colormaps need it, so data
    // beyond memory can be viewed; anything else is loaded whole.
    let (chunked, loaded) = super::lazy::open_for_upload(&args.source, &args.bricking)?;
    let frame = super::args::view_frame(
        args.view.as_deref(),
        args.view_up.as_deref(),
        &loaded.volume,
        &loaded.name,
    )?;
    let tf = args.tf.resolve(&loaded)?;
    let opacity = args
        .tf
        .opacity
        .as_deref()
        .map(OpacityRamp::parse)
        .transpose()?;
    let mut bricking = args.bricking.clone();
    bricking.slices_hint = Some(args.slices);
    let options = bricking.options(&loaded.volume)?;
    let chunked = chunked
        .map(|c| c.into_viewer_input(&args.bricking))
        .transpose()?;
    let desc = ViewerDesc {
        name: loaded.name.clone(),
        volume: Arc::new(loaded.volume),
        chunked,
        tf,
        tf_spec: args.tf.tf.clone(),
        opacity,
        options,
        pyramid: args.bricking.pyramid_options(),
        orbit,
        frame,
        slices: args.slices,
        background,
        size,
        present_mode,
        validation: args.validation,
        device: args.device.clone(),
        script,
        frames_in_flight: args.frames_in_flight,
        blend: args.blend.into(),
    };
    let report = viewer::run(desc)?;
    if let Some(path) = &args.report {
        let json = serde_json::to_string_pretty(&report)?;
        sparsevol::core::output::write_atomic(path, |w| {
            use std::io::Write;
            w.write_all(json.as_bytes())
        })?;
    }
    for m in &report.validation_messages {
        eprintln!("validation: {m}");
    }
    if args.validation && !report.validation_messages.is_empty() {
        bail!("{} validation messages", report.validation_messages.len());
    }
    Ok(())
}
