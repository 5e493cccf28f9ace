//! `flowmatch bench eigen MESH [--k 150] [--subdivide N] [--repeats R] [--threads T]
//! [--peer-threads P]`: times the eigenbasis (assemble + factor + solve) on T threads
//! ([`EigenOptions::threads`]; default: the cores) and, in the same run,
//! `scipy.sparse.linalg.eigsh` in shift-invert mode on the **same** matrices
//! (`benches/eigsh_peer.py`; L written as MatrixMarket by `sprs::io` (shortest round-trip
//! digits: the exact values), the mass as `.npy`, the same shift sigma).
//! Both sides on the same cores: the peer runs with `OMP_NUM_THREADS`, `OPENBLAS_NUM_THREADS`
//! and `MKL_NUM_THREADS` set to P (default: T), and reports the BLAS threads it actually had
//! (threadpoolctl, when installed).
//! Prints one JSON object: both thread counts, both wall times (min and max over the repeats),
//! their ratio, the largest relative eigenvalue difference, residuals and peak memory (VmHWM) of
//! both processes.

use crate::cancel::CancelToken;
use crate::cli::CliResult;
use crate::formats::npy::{write_npy, write_npy_mat};
use crate::mesh::generate::subdivide_midpoint;
use crate::mesh::io::{MeshFormat, load_mesh};
use crate::spectral::{EigenOptions, compute_eigenbasis_stats, cotangent_stiffness, lumped_mass};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Mesh file (.obj, .off, .ply).
    pub mesh: PathBuf,
    /// Number of eigenpairs.
    #[arg(long, default_value_t = 150)]
    pub k: usize,
    /// Apply this many 1-to-4 midpoint subdivisions first.
    #[arg(long, default_value_t = 0)]
    pub subdivide: usize,
    /// Timed runs of each solver (min and max are reported).
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Format, overriding the file extension (obj, off, ply).
    #[arg(long)]
    pub format: Option<String>,
    /// Directory for L.mtx and mass.npy (default: a fresh directory under the system temp dir).
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
    /// Python interpreter for the peer.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Peer script (default: benches/eigsh_peer.py of this source tree).
    #[arg(long)]
    pub peer_script: Option<PathBuf>,
    /// Skip the scipy peer.
    #[arg(long)]
    pub no_peer: bool,
    /// Solver tuning: Lanczos block size (0 = automatic).
    #[arg(long, default_value_t = 0)]
    pub block: usize,
    /// Solver tuning: largest Krylov basis before a restart (0 = automatic).
    #[arg(long, default_value_t = 0)]
    pub max_subspace: usize,
    /// Solver tuning: convergence tolerance (default of EigenOptions when absent).
    #[arg(long)]
    pub tol: Option<f64>,
    /// Threads of our solver (default: the cores).
    #[arg(long, default_value_t = crate::cli::available_threads())]
    pub threads: usize,
    /// BLAS / OpenMP threads of the scipy peer (default: --threads, the same cores).
    #[arg(long)]
    pub peer_threads: Option<usize>,
    /// Also write our eigenvectors (`evecs_flowmatch.npy`, n x k) into the work directory
    /// (to compare the bases of two runs, e.g. two thread counts).
    #[arg(long)]
    pub write_basis: bool,
}

/// Peak resident set size of this process (VmHWM), bytes.
pub fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

pub fn run(args: Args) -> CliResult {
    let format = match &args.format {
        Some(f) => Some(MeshFormat::from_name(f).ok_or(format!("unknown format {f:?}"))?),
        None => None,
    };
    let clean = load_mesh(&args.mesh, format)?;
    let mut mesh = clean.mesh;
    for _ in 0..args.subdivide {
        mesh = subdivide_midpoint(&mesh);
    }
    let n = mesh.n_vertices();
    if args.k > n {
        return Err(format!("--k {} exceeds the number of vertices ({n})", args.k).into());
    }
    let repeats = args.repeats.max(1);
    let mut opts = EigenOptions {
        block_size: args.block,
        max_subspace: args.max_subspace,
        threads: args.threads,
        ..EigenOptions::default()
    };
    if let Some(t) = args.tol {
        opts.tol = t;
    }

    // ours
    let mut ours = Vec::new();
    let mut last = None;
    for _ in 0..repeats {
        let t = Instant::now();
        let (basis, stats) = compute_eigenbasis_stats(&mesh, args.k, &opts, &CancelToken::never())?;
        ours.push(t.elapsed().as_secs_f64());
        last = Some((basis, stats));
    }
    let (basis, stats) = last.ok_or("no run")?;
    let ours_rss = peak_rss_bytes();

    // the same matrices for the peer
    let work = match &args.work_dir {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("flowmatch-bench-eigen-{}", std::process::id())),
    };
    std::fs::create_dir_all(&work).map_err(|e| format!("{}: {e}", work.display()))?;
    let l = cotangent_stiffness(&mesh);
    let mass = lumped_mass(&mesh);
    sprs::io::write_matrix_market(work.join("L.mtx"), &l)
        .map_err(|e| format!("{}: {e}", work.display()))?;
    write_npy(&work.join("mass.npy"), &[n], &mass)?;
    write_npy(
        &work.join("evals_flowmatch.npy"),
        &[basis.k()],
        &basis.evals,
    )?;
    if args.write_basis {
        write_npy_mat(&work.join("evecs_flowmatch.npy"), basis.evecs.as_ref())?;
    }

    let ours_min = ours.iter().cloned().fold(f64::INFINITY, f64::min);
    let ours_max = ours.iter().cloned().fold(0.0, f64::max);
    let mut out = serde_json::json!({
        "mesh": args.mesh.display().to_string(),
        "subdivide": args.subdivide,
        "vertices": n,
        "faces": mesh.n_faces(),
        "k": args.k,
        "sigma": stats.sigma,
        "repeats": repeats,
        "threads": args.threads,
        "work_dir": work.display().to_string(),
        "flowmatch": {
            "threads": args.threads,
            "wall_s": ours,
            "min_s": ours_min,
            "max_s": ours_max,
            "assemble_s": stats.assemble_s,
            "factor_s": stats.factor_s,
            "solve_s": stats.solve_s,
            "solve_op_s": stats.op_s,
            "solve_orth_s": stats.orth_s,
            "solve_rr_s": stats.rr_s,
            "postprocess_s": stats.postprocess_s,
            "max_residual": basis.max_residual,
            "orthonormality_error": stats.orthonormality_error,
            "block_size": stats.block_size,
            "max_subspace": stats.max_subspace,
            "block_applications": stats.block_applications,
            "restarts": stats.restarts,
            "rayleigh_ritz": stats.rayleigh_ritz,
            "robust_blocks": stats.robust_blocks,
            "full_passes": stats.full_passes,
            "factor_nnz": stats.factor_nnz,
            "peak_rss_bytes": ours_rss,
        },
    });
    if !args.no_peer {
        let script = args.peer_script.clone().unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("benches/eigsh_peer.py")
        });
        let mut cmd = std::process::Command::new(&args.python);
        // the peer's BLAS / OpenMP on as many threads as our solver (or --peer-threads)
        let peer_threads = args.peer_threads.unwrap_or(args.threads).max(1);
        for var in ["OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"] {
            cmd.env(var, peer_threads.to_string());
        }
        let output = cmd
            .arg(&script)
            .arg(&work)
            .arg(args.k.to_string())
            .arg(format!("{:.17e}", stats.sigma))
            .arg(repeats.to_string())
            .output()
            .map_err(|e| format!("cannot run {} {}: {e}", args.python, script.display()))?;
        if !output.status.success() {
            return Err(format!(
                "peer {} failed: {}",
                script.display(),
                String::from_utf8_lossy(&output.stderr)
            )
            .into());
        }
        let peer: serde_json::Value = serde_json::from_slice(&output.stdout)
            .map_err(|e| format!("peer output is not JSON: {e}"))?;
        let pe: Vec<f64> = peer["evals"]
            .as_array()
            .ok_or("peer output lacks evals")?
            .iter()
            .filter_map(|v| v.as_f64())
            .collect();
        if pe.len() != basis.k() {
            return Err(format!(
                "peer returned {} eigenvalues, expected {}",
                pe.len(),
                basis.k()
            )
            .into());
        }
        // relative difference on the non-zero eigenvalues; the zero ones relative to the
        // first non-zero one
        let c = stats.components.min(basis.k());
        let scale = basis
            .evals
            .get(c)
            .cloned()
            .unwrap_or(1.0)
            .abs()
            .max(f64::MIN_POSITIVE);
        let mut rel: f64 = 0.0;
        let mut zero_diff: f64 = 0.0;
        for (j, (a, b)) in basis.evals.iter().zip(&pe).enumerate() {
            if j < c {
                zero_diff = zero_diff.max((a - b).abs() / scale);
            } else {
                rel = rel.max((a - b).abs() / b.abs());
            }
        }
        let peer_min = peer["eigsh_min_s"].as_f64().unwrap_or(f64::NAN);
        let peer_times = peer["eigsh_s"].clone();
        let peer_max = peer_times
            .as_array()
            .map(|a| a.iter().filter_map(|v| v.as_f64()).fold(0.0, f64::max))
            .unwrap_or(f64::NAN);
        out["scipy"] = serde_json::json!({
            "threads": peer_threads,
            "blas_threads": peer["blas_threads"],
            "version": peer["scipy"],
            "wall_s": peer_times,
            "min_s": peer_min,
            "max_s": peer_max,
            "max_residual": peer["max_residual"],
            "orthonormality_error": peer["orthonormality_error"],
            "peak_rss_bytes": peer["peak_rss_bytes"],
        });
        out["ratio_min_ours_over_scipy"] = serde_json::json!(ours_min / peer_min);
        out["max_rel_eigenvalue_diff"] = serde_json::json!(rel);
        out["zero_eigenvalue_diff_rel_to_first_nonzero"] = serde_json::json!(zero_diff);
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::mesh::generate;
    use crate::spectral::cotangent_stiffness;

    #[test]
    fn matrix_market_file_gives_the_peer_the_exact_matrix() {
        let l = cotangent_stiffness(&generate::torus(2.0, 0.7, 12, 8));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("L.mtx");
        sprs::io::write_matrix_market(&path, &l).unwrap();
        let back: sprs::CsMat<f64> = sprs::io::read_matrix_market::<f64, usize, _>(&path)
            .unwrap()
            .to_csc();
        assert_eq!(back.indptr().raw_storage(), l.indptr().raw_storage());
        assert_eq!(back.indices(), l.indices());
        let bits = |m: &sprs::CsMat<f64>| m.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&l));
    }
}
