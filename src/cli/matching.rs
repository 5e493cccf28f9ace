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
    DirectBasis, FieldBasisKind, InitialMap, PipelineInput, PipelineOptions, Stage, run as run_job,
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
    /// Ground truth for the error metrics: `identity`, FILE (a vertex map; .vts/.map 1-based,
    /// .json/.txt 0-based) or SRC.vts:TGT.vts[:TGT.sym.vts] (1-based).
    #[arg(long)]
    pub ground_truth: Option<String>,
    /// Output file (stdout when absent).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print stage progress to stderr.
    #[arg(long)]
    pub verbose: bool,
}

/// Parse an initial-map file (text or JSON), see the module doc.
pub fn parse_initial_map(text: &str, name: &str) -> Result<InitialMap, String> {
    let t = text.trim_start();
    if t.starts_with('{') {
        return serde_json::from_str::<InitialMap>(t).map_err(|e| {
            format!(
                "{name}: not a JSON initial map ({{\"vertex\": [...]}} or {{\"face\": [...], \"bary\": [...]}}): {e}"
            )
        });
    }
    let mut vertex = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let s = line.trim();
        if s.is_empty() || s.starts_with('#') {
            continue;
        }
        let v: u32 = s.parse().map_err(|_| {
            format!(
                "{name}:{}: expected a 0-based vertex id, found {s:?}",
                ln + 1
            )
        })?;
        vertex.push(v);
    }
    if vertex.is_empty() {
        return Err(format!("{name}: the initial map is empty"));
    }
    Ok(InitialMap::Vertex { vertex })
}

pub fn remap(
    init: InitialMap,
    src_old_to_new: &[Option<u32>],
    tgt_old_to_new: &[Option<u32>],
    target_faces_changed: bool,
) -> Result<InitialMap, String> {
    let keep = |i: usize| src_old_to_new.get(i).copied().flatten().is_some();
    if src_old_to_new.is_empty() {
        return Ok(init);
    }
    match init {
        InitialMap::Vertex { vertex } => {
            if vertex.len() != src_old_to_new.len() {
                return Err(format!(
                    "initial map has {} entries but the source file has {} vertices",
                    vertex.len(),
                    src_old_to_new.len()
                ));
            }
            let mut out = Vec::with_capacity(vertex.len());
            for (i, v) in vertex.into_iter().enumerate() {
                if !keep(i) {
                    continue;
                }
                let nv = tgt_old_to_new
                    .get(v as usize)
                    .copied()
                    .ok_or(format!(
                        "initial map entry {i}: target vertex {v} out of range ({} vertices)",
                        tgt_old_to_new.len()
                    ))?
                    .ok_or(format!(
                        "initial map entry {i}: target vertex {v} was removed by validation"
                    ))?;
                out.push(nv);
            }
            Ok(InitialMap::Vertex { vertex: out })
        }
        InitialMap::Points { face, bary } => {
            if target_faces_changed {
                return Err(
                    "a face-based initial map cannot be used: validation removed faces of the target"
                        .into(),
                );
            }
            if face.len() != src_old_to_new.len() || bary.len() != face.len() {
                return Err(format!(
                    "initial map has {} faces / {} barycentric triples but the source file has {} vertices",
                    face.len(),
                    bary.len(),
                    src_old_to_new.len()
                ));
            }
            let (mut f2, mut b2) = (Vec::new(), Vec::new());
            for (i, (f, b)) in face.into_iter().zip(bary).enumerate() {
                if keep(i) {
                    f2.push(f);
                    b2.push(b);
                }
            }
            Ok(InitialMap::Points { face: f2, bary: b2 })
        }
    }
}

fn read_mat(path: &Path) -> Result<faer::Mat<f64>, String> {
    crate::formats::npy::read_npy_mat(path).map_err(|e| format!("{}: {e}", path.display()))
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
            let init = parse_initial_map(&text, &path.display().to_string())?;
            Some(remap(
                init,
                &src.old_to_new,
                &tgt.old_to_new,
                faces_changed(&tgt.report),
            )?)
        }
        None => None,
    };
    let ground_truth = match &args.ground_truth {
        Some(spec) => Some(crate::cli::eval::remap_ground_truth(
            crate::formats::vts::read_ground_truth(spec)?,
            &src,
            &tgt,
        )),
        None => None,
    };
    let functional_map = args.fmap.as_deref().map(read_mat).transpose()?;
    let y_basis = args.y_basis.as_deref().map(read_mat).transpose()?;
    let input = PipelineInput {
        source: Arc::new(src.mesh),
        target: Arc::new(tgt.mesh),
        initial_map: init,
        functional_map,
        y_basis,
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
    let verbose = args.verbose;
    let progress = move |s: Stage, f: f64| {
        if verbose && (f == 0.0 || f == 1.0) {
            eprintln!("[{}] {:.0}%", s.as_str(), 100.0 * f);
        }
    };
    let mut result = run_job(&input, &DirectBasis, &progress, &CancelToken::never())?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_map_formats_and_names_errors() {
        assert_eq!(
            parse_initial_map("3\n1\n\n2\n", "m").unwrap(),
            InitialMap::Vertex {
                vertex: vec![3, 1, 2]
            }
        );
        assert_eq!(
            parse_initial_map("{\"vertex\": [0, 2]}", "m").unwrap(),
            InitialMap::Vertex { vertex: vec![0, 2] }
        );
        assert_eq!(
            parse_initial_map("{\"face\": [4], \"bary\": [[0.2, 0.3, 0.5]]}", "m").unwrap(),
            InitialMap::Points {
                face: vec![4],
                bary: vec![[0.2, 0.3, 0.5]]
            }
        );
        // the form `flowmatch bim` writes carries both: the surface points win
        assert_eq!(
            parse_initial_map(
                "{\"face\": [4], \"bary\": [[0.2, 0.3, 0.5]], \"vertex\": [9]}",
                "m"
            )
            .unwrap(),
            InitialMap::Points {
                face: vec![4],
                bary: vec![[0.2, 0.3, 0.5]]
            }
        );
        let e = parse_initial_map("1\nx7\n", "m.txt").unwrap_err();
        assert!(e.contains("m.txt:2"), "{e}");
        assert!(parse_initial_map("{\"vertex\": [-1]}", "m").is_err());
    }

    #[test]
    fn remaps_vertex_ids_through_cleaning() {
        let m = InitialMap::Vertex {
            vertex: vec![2, 0, 1],
        };
        let src = [Some(0), None, Some(1)];
        let tgt = [Some(0), None, Some(1)];
        assert_eq!(
            remap(m.clone(), &src, &tgt, false).unwrap_err(),
            "initial map entry 2: target vertex 1 was removed by validation"
        );
        let m = InitialMap::Vertex {
            vertex: vec![2, 1, 0],
        };
        assert_eq!(
            remap(m, &src, &tgt, false).unwrap(),
            InitialMap::Vertex { vertex: vec![1, 0] }
        );
    }
}
