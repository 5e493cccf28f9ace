//! `flowmatch bench ...`: benchmarks of the numerical kernels on user-given meshes. Speed is
//! measured here, never asserted in tests.

use super::CliResult;

pub mod bim;
pub mod eigen;
pub mod flow;
pub mod fmap;
pub mod metrics;
pub mod pipeline;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub which: Which,
}

#[derive(clap::Subcommand, Debug)]
pub enum Which {
    /// Eigenbasis (assemble + factor + solve).
    Eigen(eigen::Args),
    /// Descriptors + functional map fit + NN conversion.
    Fmap(fmap::Args),
    /// Optimisation of Eq. (8) and flow tracing.
    Flow(flow::Args),
    /// Metrics of a match result.
    Metrics(metrics::Args),
    /// Blended Intrinsic Maps.
    Bim(bim::Args),
    /// A whole matching job, stage by stage (seconds, peak memory), against pyFM's pipeline.
    Pipeline(pipeline::Args),
}

pub fn run(args: Args) -> CliResult {
    match args.which {
        Which::Eigen(a) => eigen::run(a),
        Which::Fmap(a) => fmap::run(a),
        Which::Flow(a) => flow::run(a),
        Which::Metrics(a) => metrics::run(a),
        Which::Bim(a) => bim::run(a),
        Which::Pipeline(a) => pipeline::run(a),
    }
}
