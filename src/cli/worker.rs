//! `flowmatch worker`: computes jobs from a PostgreSQL queue shared with `flowmatch serve`
//! (see `crate::service::worker` and docs/service-scaleout.md). No HTTP API; SIGTERM finishes or
//! hands back the running jobs, then exits.

use super::CliResult;
use super::serve::init_logging;
use crate::service::WorkerConfig;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub config: WorkerConfig,
}

pub fn run(args: Args) -> CliResult {
    init_logging(&args.config.log_format);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(crate::service::worker::run(args.config))?;
    Ok(())
}
