//! `flowmatch learn DATASET_DIR --train NAMES_FILE [--validate NAMES_FILE] [--k 150] [--p 70]
//! --out MODEL`: learn the descriptor weights D and the subspace Y_p of a supervised functional
//! map (`crate::learn`, paper Eq. 2) from every ordered pair of the training shapes, and write
//! the model file (`learn::model`). Dataset layouts and ground truth as in `flowmatch eval`
//! (SCAPE: identity; TOSCA/FAUST-5k: `.vts`, densified by nearest covered vertex). Each mesh's
//! basis and descriptors are computed once. Prints a JSON report: the C errors
//! `||C - C*||_F` of every pair at uniform and learned weights, and the seconds.

use super::CliResult;
use crate::cancel::CancelToken;
use crate::descriptors::{DescriptorOptions, compute_descriptors};
use crate::eval::dataset::{Layout, dense_ground_truth, remap_ground_truth};
use crate::fmap::{pointmap_to_fmap, project};
use crate::learn::model::{Model, ModelErrors, WeightsPer};
use crate::learn::{
    LearnOptions, TrainingPair, fit_pairs, fmap_errors, learn_subspace, learn_weights,
};
use crate::mesh::io::load_mesh;
use crate::mesh::validate::CleanMesh;
use crate::spectral::{EigenOptions, Eigenbasis, compute_eigenbasis};
use faer::Mat;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Dataset folder (SCAPE: Meshes/; TOSCA/FAUST-5k: vtx_5k/ with corres/).
    pub dataset: PathBuf,
    /// Training shapes: one mesh name per line (every ordered pair among them is used).
    #[arg(long)]
    pub train: PathBuf,
    /// Validation shapes (every ordered pair among them), reported but not learned from.
    #[arg(long)]
    pub validate: Option<PathBuf>,
    /// Basis size on every shape (C is k x k).
    #[arg(long, default_value_t = 150)]
    pub k: usize,
    /// Dimension of the learned subspace Y_p.
    #[arg(long, default_value_t = 70)]
    pub p: usize,
    /// One weight per descriptor family instead of one per column.
    #[arg(long)]
    pub per_family: bool,
    /// Commutativity weight alpha of Eq. (1).
    #[arg(long, default_value_t = LearnOptions::default().alpha)]
    pub alpha: f64,
    /// Pull towards uniform weights (`learn` module doc).
    #[arg(long, default_value_t = LearnOptions::default().regularisation)]
    pub regularisation: f64,
    /// Projected L-BFGS iteration cap.
    #[arg(long, default_value_t = LearnOptions::default().max_iters)]
    pub max_iters: usize,
    /// The model file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// Names, one per line (blank lines and `#` comments skipped).
fn read_names(path: &Path) -> Result<Vec<String>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let names: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| l.split_whitespace().next().unwrap_or(l).to_string())
        .collect();
    if names.len() < 2 {
        return Err(format!(
            "{}: needs at least two mesh names (found {})",
            path.display(),
            names.len()
        ));
    }
    Ok(names)
}

/// One shape: cleaned mesh, basis, projected descriptors `A` (k x q).
struct Shape {
    name: String,
    clean: CleanMesh,
    basis: Eigenbasis,
    a: Mat<f64>,
}

fn shape(
    dir: &Path,
    layout: &Layout,
    name: &str,
    k: usize,
    opts: &DescriptorOptions,
) -> Result<(Shape, Vec<usize>), String> {
    let clean = load_mesh(&layout.mesh_path(dir, name), None).map_err(|e| e.to_string())?;
    let never = CancelToken::never();
    let basis = compute_eigenbasis(&clean.mesh, k, &EigenOptions::default(), &never)
        .map_err(|e| format!("{name}: {e}"))?;
    let d = compute_descriptors(&clean.mesh, &basis, opts, &never)
        .map_err(|e| format!("{name}: descriptors: {e}"))?;
    let mut groups = vec![0; d.values.ncols()];
    for (g, fam) in d.families.iter().enumerate() {
        for x in &mut groups[fam.start..fam.start + fam.len] {
            *x = g;
        }
    }
    let a = project(&basis, k, d.values.as_ref());
    Ok((
        Shape {
            name: name.to_string(),
            clean,
            basis,
            a,
        },
        groups,
    ))
}

/// `C*` of every ordered pair of `shapes` (`(source, target, C*)`).
fn ground_truth_fmaps(
    dir: &Path,
    layout: &Layout,
    shapes: &[Shape],
    k: usize,
) -> Result<Vec<(usize, usize, Mat<f64>)>, String> {
    let mut out = Vec::new();
    for (i, s) in shapes.iter().enumerate() {
        for (j, t) in shapes.iter().enumerate() {
            if i == j {
                continue;
            }
            let gt = remap_ground_truth(
                layout.ground_truth(dir, &s.name, &t.name)?,
                &s.clean,
                &t.clean,
            );
            let (map, _) = dense_ground_truth(&gt, &s.clean.mesh)
                .map_err(|e| format!("{} -> {}: {e}", s.name, t.name))?;
            let c = pointmap_to_fmap(&map, &s.basis, &t.basis, k, k)
                .map_err(|e| format!("{} -> {}: ground truth: {e}", s.name, t.name))?;
            out.push((i, j, c));
        }
    }
    Ok(out)
}

fn pairs<'a>(shapes: &'a [Shape], gts: &'a [(usize, usize, Mat<f64>)]) -> Vec<TrainingPair<'a>> {
    gts.iter()
        .map(|(i, j, c)| TrainingPair {
            a_source: shapes[*i].a.as_ref(),
            a_target: shapes[*j].a.as_ref(),
            evals_source: &shapes[*i].basis.evals,
            evals_target: &shapes[*j].basis.evals,
            c_star: c.as_ref(),
        })
        .collect()
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len().max(1) as f64
}

pub fn run(args: Args) -> CliResult {
    let t_all = Instant::now();
    let layout = Layout::detect(&args.dataset)?;
    let train_names = read_names(&args.train)?;
    let val_names = args.validate.as_deref().map(read_names).transpose()?;
    if args.k < 3 {
        return Err(format!("--k {} must be at least 3", args.k).into());
    }
    if args.p == 0 || args.p > args.k {
        return Err(format!("--p {} must be in 1..={}", args.p, args.k).into());
    }
    let dopts = DescriptorOptions::default();
    let t = Instant::now();
    let load = |names: &[String]| -> Result<(Vec<Shape>, Vec<usize>), String> {
        let mut shapes = Vec::new();
        let mut groups = Vec::new();
        for n in names {
            eprintln!("learn: basis and descriptors of {n}");
            let (s, g) = shape(&args.dataset, &layout, n, args.k, &dopts)?;
            shapes.push(s);
            groups = g;
        }
        Ok((shapes, groups))
    };
    let (train, groups) = load(&train_names)?;
    let val = val_names.as_deref().map(load).transpose()?;
    let shapes_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let gt_train = ground_truth_fmaps(&args.dataset, &layout, &train, args.k)?;
    let gt_val = match &val {
        Some((v, _)) => Some(ground_truth_fmaps(&args.dataset, &layout, v, args.k)?),
        None => None,
    };
    let gt_s = t.elapsed().as_secs_f64();
    let tp = pairs(&train, &gt_train);
    let lopts = LearnOptions {
        alpha: args.alpha,
        groups: args.per_family.then_some(groups),
        regularisation: args.regularisation,
        max_iters: args.max_iters,
        ..Default::default()
    };
    let never = CancelToken::never();
    let t = Instant::now();
    eprintln!("learn: weights from {} training pairs", tp.len());
    let learned = learn_weights(&tp, &lopts, &never)?;
    let learn_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let fits_uniform = fit_pairs(&tp, None, args.alpha, &never)?;
    let fits = fit_pairs(&tp, Some(&learned.weights), args.alpha, &never)?;
    let (y, y_evals) = learn_subspace(&tp, &fits, args.p)?;
    let subspace_s = t.elapsed().as_secs_f64();
    let e_train_u = fmap_errors(&tp, &fits_uniform);
    let e_train = fmap_errors(&tp, &fits);
    let (e_val_u, e_val) = match (&val, &gt_val) {
        (Some((v, _)), Some(g)) => {
            let vp = pairs(v, g);
            let u = fmap_errors(&vp, &fit_pairs(&vp, None, args.alpha, &never)?);
            let l = fmap_errors(
                &vp,
                &fit_pairs(&vp, Some(&learned.weights), args.alpha, &never)?,
            );
            (u, l)
        }
        _ => (Vec::new(), Vec::new()),
    };
    let pair_names = |shapes: &[Shape], g: &[(usize, usize, Mat<f64>)]| -> Vec<String> {
        g.iter()
            .map(|(i, j, _)| format!("{} -> {}", shapes[*i].name, shapes[*j].name))
            .collect::<Vec<_>>()
    };
    let model = Model {
        descriptors: dopts,
        k: args.k,
        alpha: args.alpha,
        weights_per: if args.per_family {
            WeightsPer::Family
        } else {
            WeightsPer::Column
        },
        weights: learned.weights.clone(),
        p: args.p,
        y_basis: (0..args.k)
            .flat_map(|i| (0..args.p).map(move |j| (i, j)))
            .map(|(i, j)| y[(i, j)])
            .collect(),
        y_eigenvalues: y_evals,
        training: train_names,
        validation: val_names.unwrap_or_default(),
        errors: ModelErrors {
            training_pairs: e_train.len(),
            training_uniform: mean(&e_train_u),
            training: mean(&e_train),
            validation_pairs: e_val.len(),
            validation_uniform: (!e_val.is_empty()).then(|| mean(&e_val_u)),
            validation: (!e_val.is_empty()).then(|| mean(&e_val)),
        },
        iterations: learned.iterations,
        stop: learned.stop,
    };
    std::fs::write(&args.out, model.to_bytes())
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    let per_pair = |names: Vec<String>, u: &[f64], l: &[f64]| -> Vec<serde_json::Value> {
        names
            .into_iter()
            .zip(u.iter().zip(l))
            .map(|(n, (u, l))| serde_json::json!({"pair": n, "uniform": u, "learned": l}))
            .collect()
    };
    let report = serde_json::json!({
        "model": args.out.display().to_string(),
        "errors": model.errors,
        "training": per_pair(pair_names(&train, &gt_train), &e_train_u, &e_train),
        "validation": match (&val, &gt_val) {
            (Some((v, _)), Some(g)) => per_pair(pair_names(v, g), &e_val_u, &e_val),
            _ => Vec::new(),
        },
        "weights": learned.weights,
        "loss_uniform": learned.loss_uniform,
        "loss": learned.loss,
        "iterations": learned.iterations,
        "evaluations": learned.evaluations,
        "stop": learned.stop,
        "trace": learned.trace,
        "seconds": {
            "shapes": shapes_s, "ground_truth": gt_s, "learn": learn_s,
            "subspace": subspace_s, "total": t_all.elapsed().as_secs_f64(),
        },
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
