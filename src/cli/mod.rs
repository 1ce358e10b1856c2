//! Command-line front end: one module per subcommand, shared data-source arguments in
//! `source`.

mod bench;
mod bench_upload;
mod convert;
mod plot;
mod prepare;
mod raycast;
mod render;
mod source;
mod stats;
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
    Info(source::SourceArgs),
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
    /// Write a data source to a file (.nrrd, or .mha MetaImage).
    Convert(convert::ConvertArgs),
    /// Open an interactive window: orbit, edit the colormap live, script sessions.
    #[cfg(feature = "viewer")]
    View(Box<view::ViewArgs>),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result: anyhow::Result<()> = match cli.command {
        Command::Raycast(args) => raycast::run(&args),
        Command::Info(src) => src.load().map(|l| {
            let v = &l.volume;
            println!(
                "{}: {:?} {} spacing {:?} range {:?}",
                l.name,
                v.dims(),
                v.voxel_type(),
                v.spacing(),
                v.range()
            );
        }),
        Command::Render(args) => render::run(args),
        Command::Stats(args) => stats::run(args),
        Command::Bench(args) => bench::run(args),
        Command::BenchUpload(args) => bench_upload::run(args),
        Command::Convert(args) => convert::run(&args),
        #[cfg(feature = "viewer")]
        Command::View(args) => view::run(*args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
