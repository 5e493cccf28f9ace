//! `flowmatch bench metrics`.

use crate::cli::CliResult;

#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> CliResult {
    crate::cli::not_built("bench metrics")
}
