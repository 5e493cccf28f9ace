//! `flowmatch bench bim SOURCE TARGET [--repeat R]`: wall-clock time of Blended Intrinsic Maps
//! per stage. There is no maintained BIM peer to run beside it; the cotangent Dirichlet
//! factorisation of the source (the flattening's solve) is timed in the same invocation as a
//! machine-load reference. `--guide` as in `flowmatch bim` (default `descriptors`: the
//! eigenbases, descriptor functional map and NN conversion are timed as `guide_s`).

use crate::cli::CliResult;
use crate::mesh::io::load_mesh;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    pub source: PathBuf,
    pub target: PathBuf,
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// BIM options as a JSON object.
    #[arg(long)]
    pub options: Option<String>,
    /// `descriptors`, `none` or a vertex-map file (see `flowmatch bim`).
    #[arg(long, default_value = "descriptors")]
    pub guide: String,
    /// Eigenbasis size for `--guide descriptors` (capped as in `flowmatch bim`).
    #[arg(long, default_value_t = 150)]
    pub k: usize,
}

pub fn run(args: Args) -> CliResult {
    let opts = crate::cli::bim::parse_options(args.options.as_deref())?;
    let src = load_mesh(&args.source, None)?;
    let tgt = load_mesh(&args.target, None)?;
    for r in 0..args.repeat.max(1) {
        let t = Instant::now();
        let topo = crate::mesh::Topology::new(&src.mesh);
        let cut = crate::bim::flatten::best_face_at(&src.mesh, &topo, 0).unwrap_or(0);
        crate::bim::flatten::flatten(&src.mesh, &topo, cut, src.mesh.n_vertices() - 1)?;
        let t_ref = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (res, _) = crate::cli::bim::guided_bim(&args.guide, args.k, &src, &tgt, &opts)?;
        let t_all = t.elapsed().as_secs_f64();
        let t_guide = res.info.timings_s.first().map_or(0.0, |x| x.1);
        let t_bim = t_all - t_guide;
        println!(
            "{}",
            serde_json::json!({
                "run": r,
                "source_vertices": src.mesh.n_vertices(),
                "target_vertices": tgt.mesh.n_vertices(),
                "guide": args.guide,
                "guide_s": t_guide,
                "bim_s": t_bim,
                "total_s": t_guide + t_bim,
                "guide_switched": res.info.guide_switched,
                "reference_flatten_s": t_ref,
                "ratio_bim_over_flatten": t_bim / t_ref,
                "stages_s": res.info.timings_s,
                "candidates": res.info.candidates,
                "groups": res.info.group_sizes,
            })
        );
    }
    Ok(())
}
