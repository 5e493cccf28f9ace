//! `flowmatch basis MESH [--k 150] [--out-dir DIR] [--threads T]`: Laplace-Beltrami eigenbasis
//! of a mesh.
//!
//! Writes `evals.npy` (k), `evecs.npy` (n x k, f64, C order) and `mass.npy` (n) into DIR and
//! prints one JSON object: sizes, the first eigenvalues, the largest residual
//! `||L x - lambda A x|| / ||A x||`, `max |Phi^T A Phi - I|` and the timings of every step.

use super::CliResult;
use crate::cancel::CancelToken;
use crate::formats::npy::{write_npy, write_npy_mat};
use crate::mesh::io::{MeshFormat, read_mesh};
use crate::mesh::validate::{ValidationOptions, validate_and_clean};
use crate::spectral::{EigenOptions, compute_eigenbasis_stats};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Mesh file (.obj, .off, .ply).
    pub mesh: PathBuf,
    /// Number of eigenpairs.
    #[arg(long, default_value_t = 150)]
    pub k: usize,
    /// Directory for evals.npy, evecs.npy, mass.npy (created if missing).
    #[arg(long, default_value = ".")]
    pub out_dir: PathBuf,
    /// Format, overriding the file extension (obj, off, ply).
    #[arg(long)]
    pub format: Option<String>,
    /// Number of eigenvalues printed in the JSON.
    #[arg(long, default_value_t = 10)]
    pub print: usize,
    /// Threads of the eigensolver (the same basis up to rounding, same signs, whatever the
    /// count; default: the cores).
    #[arg(long, default_value_t = super::available_threads())]
    pub threads: usize,
}

pub fn run(args: Args) -> CliResult {
    let t_all = Instant::now();
    let format = match &args.format {
        Some(f) => Some(MeshFormat::from_name(f).ok_or(format!("unknown format {f:?}"))?),
        None => None,
    };
    let t = Instant::now();
    let read = read_mesh(&args.mesh, format)?;
    let read_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let clean = validate_and_clean(&read.mesh, &ValidationOptions::default())
        .map_err(|e| format!("{}: {e}", args.mesh.display()))?;
    let validate_s = t.elapsed().as_secs_f64();
    let mesh = &clean.mesh;
    if args.k > mesh.n_vertices() {
        return Err(format!(
            "{}: --k {} exceeds the number of vertices ({})",
            args.mesh.display(),
            args.k,
            mesh.n_vertices()
        )
        .into());
    }
    let opts = EigenOptions {
        threads: args.threads,
        ..EigenOptions::default()
    };
    let (basis, stats) = compute_eigenbasis_stats(mesh, args.k, &opts, &CancelToken::never())
        .map_err(|e| format!("{}: {e}", args.mesh.display()))?;

    let t = Instant::now();
    std::fs::create_dir_all(&args.out_dir)
        .map_err(|e| format!("cannot create {}: {e}", args.out_dir.display()))?;
    write_npy(&args.out_dir.join("evals.npy"), &[basis.k()], &basis.evals)?;
    write_npy_mat(&args.out_dir.join("evecs.npy"), basis.evecs.as_ref())?;
    write_npy(&args.out_dir.join("mass.npy"), &[basis.n()], &basis.mass)?;
    let write_s = t.elapsed().as_secs_f64();

    let mut warnings = read.warnings.clone();
    warnings.extend(clean.report.warnings.iter().cloned());
    let out = serde_json::json!({
        "mesh": args.mesh.display().to_string(),
        "vertices": mesh.n_vertices(),
        "faces": mesh.n_faces(),
        "components": stats.components,
        "k": basis.k(),
        "threads": args.threads,
        "first_eigenvalues": &basis.evals[..args.print.min(basis.k())],
        "max_residual": basis.max_residual,
        "orthonormality_error": stats.orthonormality_error,
        "cache_key": &basis.key,
        "solver": {
            "method": stats.method,
            "sigma": stats.sigma,
            "block_size": stats.block_size,
            "max_subspace": stats.max_subspace,
            "block_applications": stats.block_applications,
            "restarts": stats.restarts,
            "rayleigh_ritz": stats.rayleigh_ritz,
            "factor_nnz": stats.factor_nnz,
            "cut_in_cluster": stats.cut_in_cluster,
        },
        "timings_s": {
            "read": read_s,
            "validate": validate_s,
            "assemble": stats.assemble_s,
            "factor": stats.factor_s,
            "solve": stats.solve_s,
            "postprocess": stats.postprocess_s,
            "write": write_s,
            "total": t_all.elapsed().as_secs_f64(),
        },
        "out_dir": args.out_dir.display().to_string(),
        "warnings": warnings,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
