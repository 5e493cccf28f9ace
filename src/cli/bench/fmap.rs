//! `flowmatch bench fmap SOURCE TARGET [--k 150] [--repeats 3] [--source-basis DIR
//! --target-basis DIR] [--peer benches/pyfm_fmap_stages.py]`: descriptors + fit (Eq. 1) + NN
//! conversion, timed per stage (minimum over repeats), against pyFM's corresponding stages run
//! in the same invocation by the Python peer script (settings of `peers/pyfm_baseline.py`).
//! Prints one JSON object with both timings and the ratio `peer / ours`.
//!
//! The eigenbases are not part of the timed stages (both sides compute them beforehand).

use crate::cancel::CancelToken;
use crate::cli::CliResult;
use crate::cli::fmap::{SaliencyKernel, load, read_basis_dir};
use crate::fmap::{FmapOptions, descriptor_functional_map, nn_vertex_map};
use crate::spectral::{EigenOptions, compute_eigenbasis};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    pub source: PathBuf,
    pub target: PathBuf,
    #[arg(long, default_value_t = 150)]
    pub k: usize,
    /// Timed repetitions (the minimum is reported), on both sides.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    #[arg(long, requires = "target_basis")]
    pub source_basis: Option<PathBuf>,
    #[arg(long, requires = "source_basis")]
    pub target_basis: Option<PathBuf>,
    /// Peer script (pyFM); skipped when set to an empty string.
    #[arg(long, default_value = "benches/pyfm_fmap_stages.py")]
    pub peer: String,
    /// Python interpreter for the peer.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Also time scipy's cKDTree at 30 and k dimensions in the peer (k-d tree reference).
    #[arg(long)]
    pub kdtree: bool,
    /// Saliency kernel (see `flowmatch fmap --saliency-kernel`).
    #[arg(long, value_enum, default_value_t = SaliencyKernel::Fast)]
    pub saliency_kernel: SaliencyKernel,
    /// Obsolete (the fast kernel is the default); accepted for old command lines.
    #[arg(long, hide = true)]
    pub fast_saliency: bool,
}

pub fn run(args: Args) -> CliResult {
    let mut warnings = Vec::new();
    let source = load(&args.source, None, &mut warnings)?;
    let target = load(&args.target, None, &mut warnings)?;
    let t = Instant::now();
    let (bn, bm) = match (&args.source_basis, &args.target_basis) {
        (Some(ds), Some(dt)) => (
            read_basis_dir(ds, &source, args.k)?,
            read_basis_dir(dt, &target, args.k)?,
        ),
        _ => (
            compute_eigenbasis(
                &source,
                args.k,
                &EigenOptions::default(),
                &CancelToken::never(),
            )?,
            compute_eigenbasis(
                &target,
                args.k,
                &EigenOptions::default(),
                &CancelToken::never(),
            )?,
        ),
    };
    let basis_s = t.elapsed().as_secs_f64();
    let mut opts = FmapOptions::default();
    opts.descriptors.fast_saliency = args.saliency_kernel.is_fast(args.fast_saliency);
    let (mut d, mut f, mut nn) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    for _ in 0..args.repeats.max(1) {
        let (c, info) =
            descriptor_functional_map(&source, &bn, &target, &bm, &opts, &CancelToken::never())?;
        let t = Instant::now();
        let map = nn_vertex_map(c.as_ref(), &bn, &bm)?;
        nn = nn.min(t.elapsed().as_secs_f64());
        d = d.min(info.descriptors_s);
        f = f.min(info.fit_s);
        std::hint::black_box(map);
    }
    let ours = d + f + nn;
    let mut out = serde_json::json!({
        "source": args.source.display().to_string(),
        "target": args.target.display().to_string(),
        "n_source": source.n_vertices(),
        "n_target": target.n_vertices(),
        "k": args.k,
        "repeats": args.repeats,
        "threads": rayon::current_num_threads(),
        "basis_s": basis_s,
        "ours": {
            "descriptors_s": d, "fit_s": f, "nn_conversion_s": nn, "total_s": ours,
            "descriptor_columns": opts.descriptors.count(), "fast_saliency": opts.descriptors.fast_saliency, "fit_size": [args.k, args.k],
        },
        "warnings": warnings,
    });
    if !args.peer.is_empty() {
        let mut cmd = std::process::Command::new(&args.python);
        cmd.arg(&args.peer)
            .arg(&args.source)
            .arg(&args.target)
            .arg("--k")
            .arg(args.k.to_string())
            .arg("--repeats")
            .arg(args.repeats.max(1).to_string());
        if args.kdtree {
            cmd.arg("--kdtree");
        }
        let o = cmd
            .output()
            .map_err(|e| format!("cannot run peer {} {}: {e}", args.python, args.peer))?;
        if !o.status.success() {
            return Err(format!(
                "peer {} failed: {}",
                args.peer,
                String::from_utf8_lossy(&o.stderr)
            )
            .into());
        }
        let peer: serde_json::Value = serde_json::from_slice(&o.stdout)
            .map_err(|e| format!("peer output is not JSON: {e}"))?;
        let pt = peer["total_s"].as_f64().unwrap_or(f64::NAN);
        out["peer"] = peer;
        out["ratio_peer_over_ours"] = serde_json::json!(pt / ours);
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
