//! `flowmatch mesh-info MESH`: the validation report as JSON.

use super::CliResult;
use crate::mesh::io::{MeshFormat, load_mesh};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Mesh file (.obj, .off, .ply).
    pub mesh: PathBuf,
    /// Format, overriding the file extension (obj, off, ply).
    #[arg(long)]
    pub format: Option<String>,
}

pub fn run(args: Args) -> CliResult {
    let format = match &args.format {
        Some(f) => Some(MeshFormat::from_name(f).ok_or(format!("unknown format {f:?}"))?),
        None => None,
    };
    let clean = load_mesh(&args.mesh, format)?;
    println!("{}", serde_json::to_string_pretty(&clean.report)?);
    Ok(())
}
