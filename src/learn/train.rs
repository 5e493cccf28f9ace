//! A whole model from shapes with known maps: each shape's basis and projected descriptors
//! (computed once per shape), the ground-truth functional maps C* of the given pairs, the
//! weights D ([`super::learn_weights`]), the subspace Y_p ([`super::learn_subspace`]) and the
//! C errors at uniform and learned weights, as a [`Model`]. Used by the service's training jobs
//! (`POST /v1/models` with a JSON body); pure numerics on meshes already read and cleaned.

use super::model::{Model, ModelErrors, WeightsPer};
use super::{
    LearnError, LearnOptions, TrainingPair, fit_pairs, fmap_errors, learn_subspace, learn_weights,
};
use crate::cancel::CancelToken;
use crate::descriptors::{DescriptorOptions, compute_descriptors};
use crate::fmap::{pointmap_to_fmap, project};
use crate::mesh::Mesh;
use crate::spectral::{EigenOptions, Eigenbasis, compute_eigenbasis};
use faer::Mat;

/// Options of [`train`].
#[derive(Clone, Debug, PartialEq)]
pub struct TrainOptions {
    /// Basis size on every shape (C is k x k).
    pub k: usize,
    /// Dimension of Y_p.
    pub p: usize,
    /// One weight per descriptor family instead of one per column.
    pub per_family: bool,
    /// alpha, regularisation, iteration cap and tolerance (`groups` is set from `per_family`).
    pub learn: LearnOptions,
    pub descriptors: DescriptorOptions,
}

/// The steps [`train`] reports progress of, each with a fraction in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrainStep {
    /// Bases and projected descriptors of the shapes.
    Shapes,
    /// C* of every pair.
    GroundTruth,
    /// The weights D (projected L-BFGS).
    Weights,
    /// Y_p and the errors.
    Subspace,
}

/// One training pair: indices into the shapes and the dense ground-truth map (source vertex ->
/// target vertex, one entry per source vertex).
#[derive(Clone, Debug)]
pub struct KnownMap {
    pub source: usize,
    pub target: usize,
    pub map: Vec<u32>,
}

struct Shape {
    basis: Eigenbasis,
    a: Mat<f64>,
}

/// Learn a model from `shapes` (names and cleaned meshes) and the `pairs` between them.
pub fn train(
    shapes: &[(String, &Mesh)],
    pairs: &[KnownMap],
    opts: &TrainOptions,
    progress: &dyn Fn(TrainStep, f64),
    cancel: &CancelToken,
) -> Result<Model, LearnError> {
    if pairs.is_empty() {
        return Err(LearnError::NoPairs);
    }
    if opts.k < 3 {
        return Err(LearnError::InvalidOption(format!(
            "k = {} must be at least 3",
            opts.k
        )));
    }
    if opts.p == 0 || opts.p > opts.k {
        return Err(LearnError::InvalidOption(format!(
            "p = {} must be in 1..={}",
            opts.p, opts.k
        )));
    }
    for (i, m) in pairs.iter().enumerate() {
        let (Some(s), Some(t)) = (shapes.get(m.source), shapes.get(m.target)) else {
            return Err(LearnError::Shape {
                pair: i,
                reason: format!("shape {} or {} does not exist", m.source, m.target),
            });
        };
        let nt = t.1.n_vertices();
        if m.map.len() != s.1.n_vertices() || m.map.iter().any(|&v| v as usize >= nt) {
            return Err(LearnError::Shape {
                pair: i,
                reason: format!(
                    "the map must have one target vertex (< {nt}) per source vertex ({})",
                    s.1.n_vertices()
                ),
            });
        }
    }
    let mut groups = Vec::new();
    let mut computed = Vec::with_capacity(shapes.len());
    for (i, (name, mesh)) in shapes.iter().enumerate() {
        progress(TrainStep::Shapes, i as f64 / shapes.len() as f64);
        cancel.check()?;
        let shape_err = |reason: String| LearnError::Shape {
            pair: i,
            reason: format!("shape {name}: {reason}"),
        };
        let basis = compute_eigenbasis(mesh, opts.k, &EigenOptions::default(), cancel)
            .map_err(|e| shape_err(format!("basis: {e}")))?;
        let d = compute_descriptors(mesh, &basis, &opts.descriptors, cancel)
            .map_err(|e| shape_err(format!("descriptors: {e}")))?;
        groups = vec![0; d.values.ncols()];
        for (g, fam) in d.families.iter().enumerate() {
            for x in &mut groups[fam.start..fam.start + fam.len] {
                *x = g;
            }
        }
        let a = project(&basis, opts.k, d.values.as_ref());
        computed.push(Shape { basis, a });
    }
    progress(TrainStep::GroundTruth, 0.0);
    let mut c_stars = Vec::with_capacity(pairs.len());
    for (i, m) in pairs.iter().enumerate() {
        cancel.check()?;
        let (s, t) = (&computed[m.source], &computed[m.target]);
        let c = pointmap_to_fmap(&m.map, &s.basis, &t.basis, opts.k, opts.k).map_err(|e| {
            LearnError::Shape {
                pair: i,
                reason: format!("ground truth: {e}"),
            }
        })?;
        c_stars.push(c);
        progress(TrainStep::GroundTruth, (i + 1) as f64 / pairs.len() as f64);
    }
    let tp: Vec<TrainingPair<'_>> = pairs
        .iter()
        .zip(&c_stars)
        .map(|(m, c)| TrainingPair {
            a_source: computed[m.source].a.as_ref(),
            a_target: computed[m.target].a.as_ref(),
            evals_source: &computed[m.source].basis.evals,
            evals_target: &computed[m.target].basis.evals,
            c_star: c.as_ref(),
        })
        .collect();
    progress(TrainStep::Weights, 0.0);
    let lopts = LearnOptions {
        groups: opts.per_family.then_some(groups),
        ..opts.learn.clone()
    };
    let learned = learn_weights(&tp, &lopts, cancel)?;
    progress(TrainStep::Subspace, 0.0);
    let alpha = opts.learn.alpha;
    let fits_uniform = fit_pairs(&tp, None, alpha, cancel)?;
    let fits = fit_pairs(&tp, Some(&learned.weights), alpha, cancel)?;
    let (y, y_evals) = learn_subspace(&tp, &fits, opts.p)?;
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len().max(1) as f64;
    let (e_uniform, e_learned) = (fmap_errors(&tp, &fits_uniform), fmap_errors(&tp, &fits));
    progress(TrainStep::Subspace, 1.0);
    Ok(Model {
        descriptors: opts.descriptors.clone(),
        k: opts.k,
        alpha,
        weights_per: if opts.per_family {
            WeightsPer::Family
        } else {
            WeightsPer::Column
        },
        weights: learned.weights,
        p: opts.p,
        y_basis: (0..opts.k)
            .flat_map(|i| (0..opts.p).map(move |j| (i, j)))
            .map(|(i, j)| y[(i, j)])
            .collect(),
        y_eigenvalues: y_evals,
        training: shapes.iter().map(|(n, _)| n.clone()).collect(),
        validation: Vec::new(),
        errors: ModelErrors {
            training_pairs: e_learned.len(),
            training_uniform: mean(&e_uniform),
            training: mean(&e_learned),
            validation_pairs: 0,
            validation_uniform: None,
            validation: None,
        },
        iterations: learned.iterations,
        stop: learned.stop,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate::{bend_along_x, capsule};

    /// Two poses of a capsule with the identity map both ways: a valid model whose learned
    /// weights fit the training pairs at least as well as uniform ones; bad maps are refused.
    #[test]
    fn a_model_from_two_poses_fits_its_training_pairs() {
        let a = capsule(0.25, 0.75, 12, 6, 3);
        let b = bend_along_x(&a, 3.0);
        let n = a.n_vertices() as u32;
        let id: Vec<u32> = (0..n).collect();
        let shapes = [("a".to_string(), &a), ("b".to_string(), &b)];
        let pairs = [
            KnownMap {
                source: 0,
                target: 1,
                map: id.clone(),
            },
            KnownMap {
                source: 1,
                target: 0,
                map: id.clone(),
            },
        ];
        let opts = TrainOptions {
            k: 12,
            p: 6,
            per_family: false,
            learn: LearnOptions {
                max_iters: 20,
                ..LearnOptions::default()
            },
            descriptors: DescriptorOptions::default(),
        };
        let steps = std::sync::Mutex::new(Vec::new());
        let m = train(
            &shapes,
            &pairs,
            &opts,
            &|s, f| steps.lock().unwrap().push((s, f)),
            &CancelToken::never(),
        )
        .unwrap();
        m.validate().unwrap();
        assert_eq!((m.k, m.p, m.training.len()), (12, 6, 2));
        assert_eq!(m.errors.training_pairs, 2);
        assert!(m.errors.training <= m.errors.training_uniform * (1.0 + 1e-9));
        assert_eq!(Model::from_bytes(&m.to_bytes()).unwrap(), m);
        let steps = steps.into_inner().unwrap();
        assert_eq!(steps.first().map(|s| s.0), Some(TrainStep::Shapes));
        assert_eq!(steps.last(), Some(&(TrainStep::Subspace, 1.0)));
        let mut bad = pairs.to_vec();
        bad[0].map.pop();
        assert!(matches!(
            train(&shapes, &bad, &opts, &|_, _| {}, &CancelToken::never()),
            Err(LearnError::Shape { pair: 0, .. })
        ));
        assert!(matches!(
            train(&shapes, &[], &opts, &|_, _| {}, &CancelToken::never()),
            Err(LearnError::NoPairs)
        ));
    }
}
