//! `flowmatch serve`: the HTTP matching service (see `crate::service` and docs/service.md).
//! Every setting has a default; flags and `FLOWMATCH_*` environment variables override them.

use super::CliResult;
use crate::service::Config;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub config: Config,
}

pub fn run(args: Args) -> CliResult {
    init_logging(&args.config.worker.log_format);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(crate::service::serve(args.config))?;
    Ok(())
}

/// Logs to stderr: `FLOWMATCH_LOG` filter (default `info,sqlx=warn`), `text` or `json`.
pub fn init_logging(format: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("FLOWMATCH_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,sqlx=warn"));
    let fmt = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if format == "json" {
        fmt.json().with_current_span(true).try_init().ok();
    } else {
        fmt.try_init().ok();
    }
}
