//! `flowmatch serve`.

use super::CliResult;

#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> CliResult {
    super::not_built("serve")
}
