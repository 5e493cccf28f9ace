//! `flowmatch match SOURCE TARGET [--init MAP] [--fmap C.npy] ...`: one matching job, result JSON.
//!
//! `MAP` is the initial map T0 (source -> target; Blended Intrinsic Maps when absent): a text file with one 0-based target vertex id
//! per source vertex, or JSON `{"vertex": [...]}` or `{"face": [...], "bary": [[a, b, c], ...]}`.
//! `--fmap` is a k x k matrix (.npy) in the bases `flowmatch basis` writes for the same meshes and k.
//! Vertex ids refer to the files as read; when validation removes unreferenced vertices they are
//! translated to the cleaned meshes (and the result refers to the cleaned meshes, with a warning).

use super::CliResult;
use crate::cancel::CancelToken;
use crate::mesh::io::load_mesh;
use crate::pipeline::{
    ComputedBasis, FieldBasisKind, PipelineInput, PipelineOptions, Stage, run as run_job,
};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Source mesh N (.obj, .off, .ply).
    pub source: PathBuf,
    /// Target mesh M.
    pub target: PathBuf,
    /// Initial map T0: text (one 0-based target vertex per line) or JSON. When absent, T0 is
    /// computed by Blended Intrinsic Maps (closed genus-0 meshes only).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Functional map C (k x k, .npy); estimated from descriptors when absent.
    #[arg(long)]
    pub fmap: Option<PathBuf>,
    /// Laplace-Beltrami basis size.
    #[arg(long, default_value_t = 150)]
    pub k: usize,
    /// Number of vector fields.
    #[arg(long, default_value_t = 50)]
    pub fields: usize,
    /// Regularisation of the nuclear norm, Eq. (9).
    #[arg(long, default_value_t = 1e-3)]
    pub eps: f64,
    /// Iteration cap of L-BFGS.
    #[arg(long, default_value_t = 200)]
    pub max_iters: usize,
    /// Vector-field basis: `hodge` or `laplace-beltrami`.
    #[arg(long, default_value = "hodge")]
    pub field_basis: String,
    /// Basis Y_p of Eq. (8) (k x p, .npy).
    #[arg(long)]
    pub y_basis: Option<PathBuf>,
    /// A model from `flowmatch learn`: C is the fit of Eq. (2) with its learned weights D
    /// (unless `--fmap`), Y_p its subspace (unless `--y-basis`); `--k` must be the model's k.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Ground truth for the error metrics: `identity`, FILE (a vertex map; .vts/.map 1-based,
    /// .json/.txt 0-based) or SRC.vts:TGT.vts[:TGT.sym.vts] (1-based).
    #[arg(long)]
    pub ground_truth: Option<String>,
    /// Job options as a JSON object (fields of `PipelineOptions`, e.g. `{"refine": {"enabled":
    /// false}}`), applied over the flags above.
    #[arg(long)]
    pub options: Option<String>,
    /// Output file (stdout when absent).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print stage progress to stderr.
    #[arg(long)]
    pub verbose: bool,
    /// Threads of the eigensolver (the same bases whatever the count; default: the cores).
    #[arg(long, default_value_t = super::available_threads())]
    pub threads: usize,
}

fn read_mat(path: &Path) -> Result<faer::Mat<f64>, String> {
    crate::formats::npy::read_npy_mat(path).map_err(|e| format!("{}: {e}", path.display()))
}

/// `base` with the fields of the JSON object `json` replaced (one level deep for nested objects).
pub(crate) fn merge_options(base: &PipelineOptions, json: &str) -> Result<PipelineOptions, String> {
    let over: serde_json::Value =
        serde_json::from_str(json).map_err(|e| format!("--options: not JSON: {e}"))?;
    let serde_json::Value::Object(over) = over else {
        return Err("--options: expected a JSON object".into());
    };
    let mut v = serde_json::to_value(base).map_err(|e| e.to_string())?;
    for (key, val) in over {
        match (v.get_mut(&key), val) {
            (Some(serde_json::Value::Object(dst)), serde_json::Value::Object(src)) => {
                dst.extend(src);
            }
            (_, val) => {
                v[&key] = val;
            }
        }
    }
    serde_json::from_value(v).map_err(|e| format!("--options: {e}"))
}

pub fn run(args: Args) -> CliResult {
    let field_basis = match args.field_basis.as_str() {
        "hodge" => FieldBasisKind::Hodge,
        "laplace-beltrami" | "laplace_beltrami" | "lb" => FieldBasisKind::LaplaceBeltrami,
        other => {
            return Err(format!(
                "--field-basis: unknown basis {other:?} (expected hodge or laplace-beltrami)"
            )
            .into());
        }
    };
    let src = load_mesh(&args.source, None)?;
    let tgt = load_mesh(&args.target, None)?;
    let faces_changed = |r: &crate::mesh::validate::ValidationReport| {
        r.removed_duplicate_faces + r.removed_degenerate_faces + r.removed_component_faces > 0
    };
    let src_changed = src.report.removed_vertices > 0;
    let tgt_changed = tgt.report.removed_vertices > 0 || faces_changed(&tgt.report);
    let init = match &args.init {
        Some(path) => {
            let text =
                std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
            let init = crate::eval::parse_initial_map(&text, &path.display().to_string())?;
            Some(crate::eval::remap_initial_map(
                init,
                &src.old_to_new,
                &tgt.old_to_new,
                faces_changed(&tgt.report),
            )?)
        }
        None => None,
    };
    let ground_truth = match &args.ground_truth {
        Some(spec) => Some(crate::eval::remap_ground_truth(
            crate::formats::vts::read_ground_truth(spec)?,
            &src,
            &tgt,
        )),
        None => None,
    };
    let functional_map = args.fmap.as_deref().map(read_mat).transpose()?;
    let y_basis = args.y_basis.as_deref().map(read_mat).transpose()?;
    let model = args
        .model
        .as_deref()
        .map(super::fmap::read_model)
        .transpose()?
        .map(Arc::new);
    let input = PipelineInput {
        source: Arc::new(src.mesh),
        target: Arc::new(tgt.mesh),
        initial_map: init,
        functional_map,
        y_basis,
        model,
        ground_truth,
        options: PipelineOptions {
            k: args.k,
            fields: args.fields,
            eps: args.eps,
            max_iters: args.max_iters,
            field_basis,
            ..Default::default()
        },
    };
    let mut input = input;
    if let Some(o) = &args.options {
        input.options = merge_options(&input.options, o)?;
    }
    let verbose = args.verbose;
    let progress = move |s: Stage, f: f64| {
        if verbose && (f == 0.0 || f == 1.0) {
            eprintln!("[{}] {:.0}%", s.as_str(), 100.0 * f);
        }
    };
    let mut result = run_job(
        &input,
        &ComputedBasis::with_threads(args.threads),
        &progress,
        &CancelToken::never(),
    )?;
    let mut w = Vec::new();
    w.extend(src.report.warnings.iter().map(|x| format!("source: {x}")));
    w.extend(tgt.report.warnings.iter().map(|x| format!("target: {x}")));
    if src_changed || tgt_changed {
        w.push("vertex/face ids in the result refer to the cleaned meshes".to_string());
    }
    w.append(&mut result.warnings);
    result.warnings = w;
    let json = serde_json::to_string(&result)?;
    match &args.out {
        Some(p) => std::fs::write(p, json).map_err(|e| format!("{}: {e}", p.display()))?,
        None => println!("{json}"),
    }
    Ok(())
}
