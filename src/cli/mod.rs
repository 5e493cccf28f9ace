//! The `flowmatch` command line. `main.rs` only parses and dispatches; each subcommand lives in
//! its own file with an `Args` struct and a `run` function.

pub mod basis;
pub mod bench;
pub mod bim;
pub mod eval;
pub mod fmap;
pub mod keys;
pub mod learn;
pub mod matching;
pub mod mesh_info;
pub mod plot;
pub mod serve;
pub mod worker;

use clap::{Parser, Subcommand};

/// The default of every `--threads`: the cores available to this process.
pub fn available_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// Error type of CLI commands: any error with a readable message chain.
pub type CliResult = Result<(), Box<dyn std::error::Error + Send + Sync>>;

#[derive(Parser, Debug)]
#[command(
    name = "flowmatch",
    version,
    about = "Continuous shape correspondence by vector field flow"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

// `serve`'s settings make its variant the largest by far; the command is parsed once at start.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the HTTP matching service.
    Serve(serve::Args),
    /// API keys of `serve --auth required`: create, list, revoke.
    Keys(keys::Args),
    /// Compute jobs from a PostgreSQL queue shared with `serve --compute off` (no HTTP API).
    Worker(worker::Args),
    /// Print the validation report of a mesh as JSON.
    MeshInfo(mesh_info::Args),
    /// Compute the Laplace-Beltrami eigenbasis of a mesh.
    Basis(basis::Args),
    /// Estimate a functional map between two meshes (and its NN / ZoomOut point maps).
    Fmap(fmap::Args),
    /// Learn a supervised functional map model (descriptor weights D and subspace Y_p).
    Learn(learn::Args),
    /// Match two meshes: optimal vector field flow from an initial map.
    Match(matching::Args),
    /// Blended Intrinsic Maps: a continuous initial map between two genus-0 meshes.
    Bim(bim::Args),
    /// Evaluate methods on a benchmark dataset.
    Eval(eval::Args),
    /// Benchmarks of the numerical kernels.
    Bench(bench::Args),
}

pub fn run(cli: Cli) -> CliResult {
    match cli.command {
        Command::Serve(a) => serve::run(a),
        Command::Worker(a) => worker::run(a),
        Command::Keys(a) => keys::run(a),
        Command::MeshInfo(a) => mesh_info::run(a),
        Command::Basis(a) => basis::run(a),
        Command::Fmap(a) => fmap::run(a),
        Command::Learn(a) => learn::run(a),
        Command::Match(a) => matching::run(a),
        Command::Bim(a) => bim::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Bench(a) => bench::run(a),
    }
}
