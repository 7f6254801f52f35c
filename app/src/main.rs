//! `cns-edit`: opens the editor without a subcommand, runs headless with one.

use clap::Parser;
use cns_edit_app::cli::Cli;
use tracing_subscriber::EnvFilter;

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    // Before any tensor: freed tensors are reused in place instead of mapped afresh.
    cns_edit_engine::allocator::tune();
    // Before any thread: candle's spinning element-wise pool would take the kernels' cores.
    cns_edit_engine::threads::configure();
    let cli = Cli::parse();
    let result = match cli.command {
        Some(command) => {
            // A closed stdout (`cns-edit info big.obj | head -1`) ends a command as it ends
            // `cat`, by SIGPIPE, instead of a panic in `println!` (Rust ignores SIGPIPE). The
            // editor keeps ignoring it: a closed log pipe must not take the window down.
            sigpipe::reset();
            // On a rayon worker, so the command's kernels start in place.
            cns_edit_engine::threads::on_pool(|| cns_edit_app::cli::run(command))
        }
        None => cns_edit_app::editor::run(cli.res, cli.file),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
