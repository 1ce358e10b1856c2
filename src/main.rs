//! The `sparsevol` command line.

mod cli;

/// mimalloc instead of the system allocator: a colormap change allocates many small
/// signature vectors while clustering, and glibc's malloc and free took ~10 % of it
/// (brain 60.7 -> 57.0 ms, vessels 71.7 -> 69.9 ms). The library leaves the choice to
/// the application that embeds it.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    cli::main()
}
