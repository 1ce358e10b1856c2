//! Command-line front end: one module per subcommand, shared data-source arguments in
//! `source`.

mod args;
mod bench;
mod bench_upload;
mod calibrate;
mod channels;
mod convert;
mod info;
mod lazy;
mod message;
mod plot;
mod prepare;
mod raycast;
mod render;
mod source;
mod stats;
mod turntable;
#[cfg(feature = "viewer")]
mod view;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "sparsevol",
    version,
    about = "Render large sparse volumes fast"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print what a data source holds.
    Info(info::InfoArgs),
    /// Render a data set on the GPU (headless) to a PNG.
    Render(render::RenderArgs),
    /// Software ray casting, standard or adaptive (`--compare`: both, seed Table 4.1).
    Raycast(Box<raycast::RaycastArgs>),
    /// Bricking statistics of a data set: the seed's tables.
    Stats(stats::StatsArgs),
    /// The seed's bricking tables for several data sets and strategies.
    Bench(bench::BenchArgs),
    /// Sweep the staging knobs (chunk size, count, gather) for upload bandwidth.
    BenchUpload(bench_upload::BenchUploadArgs),
    /// Measure this device's frame-cost coefficients for the bricking (writes them to
    /// ~/.config/sparsevol/cost.json).
    Calibrate(calibrate::CalibrateArgs),
    /// Write a data source to a file (.nrrd, or .mha MetaImage).
    Convert(convert::ConvertArgs),
    /// Open an interactive window: orbit, edit the colormap live, script sessions.
    #[cfg(feature = "viewer")]
    View(Box<view::ViewArgs>),
}

pub fn main() -> ExitCode {
    restore_sigpipe();
    let cli = Cli::parse();
    let result: anyhow::Result<()> = match cli.command {
        Command::Raycast(args) => raycast::run(&args),
        Command::Info(args) => info::run(&args),
        Command::Render(args) => render::run(args),
        Command::Stats(args) => stats::run(args),
        Command::Bench(args) => bench::run(args),
        Command::BenchUpload(args) => bench_upload::run(args),
        Command::Calibrate(args) => calibrate::run(args),
        Command::Convert(args) => convert::run(&args),
        #[cfg(feature = "viewer")]
        Command::View(args) => view::run(*args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", message::render(&e));
            ExitCode::FAILURE
        }
    }
}

/// Rust ignores SIGPIPE, so `println!` into a closed pipe (`sparsevol bench | head -1`)
/// panics (exit 101). Restore the default: the process ends quietly when its reader
/// is gone, as every Unix filter does.
fn restore_sigpipe() {
    #[cfg(target_os = "linux")]
    // SAFETY: called first thing in main, before any other thread exists; SIG_DFL is
    // a valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}
