//! `flowmatch bim SOURCE TARGET [--out map.json]`: Blended Intrinsic Maps from SOURCE to TARGET.
//! Writes the map in the `flowmatch match --init` JSON form `{"face", "bary", "vertex"}`
//! (0-based, one entry per source vertex of the cleaned mesh) and prints the run's info as JSON.

use super::CliResult;
use crate::bim::{BimOptions, blended_intrinsic_map};
use crate::mesh::io::load_mesh;
use crate::pipeline::MapOutput;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Source mesh N (the map goes from N to M).
    pub source: PathBuf,
    /// Target mesh M.
    pub target: PathBuf,
    /// Where to write the map JSON (stdout summary only when absent).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// BIM options as a JSON object (fields of `BimOptions`; missing fields take defaults).
    #[arg(long)]
    pub options: Option<String>,
}

/// `--options` as [`BimOptions`] (defaults when absent; unknown fields are refused).
pub fn parse_options(options: Option<&str>) -> Result<BimOptions, serde_json::Error> {
    options.map_or_else(|| Ok(BimOptions::default()), serde_json::from_str)
}

pub fn run(args: Args) -> CliResult {
    let opts = parse_options(args.options.as_deref())?;
    let src = load_mesh(&args.source, None)?;
    let tgt = load_mesh(&args.target, None)?;
    let res = blended_intrinsic_map(&src.mesh, &tgt.mesh, &opts, &AtomicBool::new(false))?;
    if let Some(out) = &args.out {
        let m = MapOutput::from_points(&tgt.mesh, &res.map);
        std::fs::write(out, serde_json::to_vec(&m)?)?;
        for (g, gm) in res.group_maps.iter().enumerate() {
            let path = out.with_extension(format!("group{g}.json"));
            std::fs::write(
                path,
                serde_json::to_vec(&MapOutput::from_points(&tgt.mesh, gm))?,
            )?;
        }
    }
    println!("{}", serde_json::to_string_pretty(&res.info)?);
    Ok(())
}
