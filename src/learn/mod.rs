//! Supervised functional maps (paper §3.1, Eq. 2; Corman, Ovsjanikov, Chambolle, "Supervised
//! Descriptor Learning for Non-Rigid Shape Matching", ECCV 2014 workshops, [COC14]): the
//! descriptor weights D and the reliable subspace Y_p learned from training pairs with known
//! maps. Conventions of DESIGN.md §1 (`C` is k_N x k_M, target coefficients to source ones).
//!
//! **Weights.** For a pair with projected descriptors `A_N` (k_N x q), `A_M` (k_M x q), the
//! weighted Eq. (1) (`crate::fmap::estimate`, weights = the diagonal of D) decouples over the
//! rows of C: with `v = diag(D)^2`,
//! ```text
//! H_i(v) x_i = b_i(v),  H_i = A_M diag(v) A_M^T + alpha diag_j (lambda_M,j - lambda_N,i)^2 + rho(v) I,
//!                       b_i = A_M diag(v) a_N,i^T
//! ```
//! (`rho` the ridge `1e-12 tr(G) / k_M` of `estimate`). The loss `L(v) = sum_pairs
//! ||C(v) - C*||_F^2` (`C*` = C_T of the ground-truth map) is differentiated exactly by one
//! adjoint solve per row on the same Cholesky factor: `y_i = H_i^{-1} 2 (x_i - x*_i)` and
//! ```text
//! dL/dv_t = sum_i (y_i . a_M,t) (a_N,i,t - x_i . a_M,t)  -  (sum_i y_i . x_i) drho/dv_t
//! ```
//! **Scale and regularisation.** C(v) depends on the scale of v only through its balance with
//! alpha; we fix the scale by learning over `u >= 0` with `v = u / mean(u)` (mean weight 1,
//! so `alpha` keeps its meaning), and add `reg * mean_t (v_t - 1)^2` (a pull towards the plain
//! Eq. (1), our choice; [COC14] regularise the weights' size). The loss is divided by its
//! value at uniform weights, so the objective starts at 1. Minimised over the box `u >= 0` by
//! the projected L-BFGS of [`crate::flow::lbfgs::minimize_bounded`]. `groups` ties columns
//! (one weight per descriptor family).
//!
//! **Subspace.** With D fixed, `Y_p` (k_M x p, orthonormal columns) minimises
//! `sum_i ||(C_i - C*_i) Y_p||_F^2`: the p eigenvectors of smallest eigenvalue of
//! `S = sum_i (C_i - C*_i)^T (C_i - C*_i)` (k_M x k_M). It lives in the target's LB basis: it
//! transfers to other targets as far as their bases agree, which the sign convention of
//! `spectral` (canonical signs) gives for the well-separated eigenvalues; functions whose sign
//! or order changes between the training meshes have large errors in S and are left out of
//! Y_p by construction (see docs/design.md).

pub mod model;
pub mod train;

use crate::cancel::{CancelToken, Canceled};
use crate::flow::lbfgs::{LbfgsOptions, StopReason, minimize_bounded};
use crate::fmap::estimate::{NormalEquations, solve_factored};
use crate::fmap::{EstimateOptions, FmapError, estimate};
use faer::{Mat, MatRef};
use rayon::prelude::*;

/// Why learning failed.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum LearnError {
    #[error("no training pairs")]
    NoPairs,
    #[error("training pair {pair}: {reason}")]
    Shape { pair: usize, reason: String },
    #[error("invalid option: {0}")]
    InvalidOption(String),
    #[error("training pair {pair}: {source}")]
    Fmap {
        pair: usize,
        #[source]
        source: FmapError,
    },
    #[error("symmetric eigensolver: {0}")]
    Eigen(String),
    #[error(transparent)]
    Canceled(#[from] Canceled),
}

/// One training pair: projected descriptors, eigenvalues and the ground-truth functional map.
#[derive(Clone, Copy, Debug)]
pub struct TrainingPair<'a> {
    /// `A_N = Phi_N^+ F_N` (k_N x q).
    pub a_source: MatRef<'a, f64>,
    /// `A_M = Phi_M^+ F_M` (k_M x q).
    pub a_target: MatRef<'a, f64>,
    /// lambda_N (k_N) and lambda_M (k_M).
    pub evals_source: &'a [f64],
    pub evals_target: &'a [f64],
    /// `C*` (k_N x k_M): `C_T` of the ground-truth map.
    pub c_star: MatRef<'a, f64>,
}

impl TrainingPair<'_> {
    fn check(&self, pair: usize, q: usize) -> Result<(), LearnError> {
        let (kn, km) = (self.a_source.nrows(), self.a_target.nrows());
        let bad = |reason: String| Err(LearnError::Shape { pair, reason });
        if self.a_source.ncols() != q || self.a_target.ncols() != q {
            return bad(format!(
                "{} / {} descriptor columns, expected {q}",
                self.a_source.ncols(),
                self.a_target.ncols()
            ));
        }
        if self.evals_source.len() != kn || self.evals_target.len() != km {
            return bad("eigenvalues do not match the descriptor coefficients".into());
        }
        if self.c_star.nrows() != kn || self.c_star.ncols() != km {
            return bad(format!(
                "C* is {} x {}, expected {kn} x {km}",
                self.c_star.nrows(),
                self.c_star.ncols()
            ));
        }
        if kn == 0 || km == 0 {
            return bad("empty basis".into());
        }
        Ok(())
    }
}

/// Options of [`learn_weights`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnOptions {
    /// Commutativity weight of Eq. (1), as `fmap::EstimateOptions::alpha`.
    pub alpha: f64,
    /// The group (weight index) of every descriptor column (length q, values `0..n_groups`);
    /// `None` = one weight per column.
    pub groups: Option<Vec<usize>>,
    /// `reg` of the module doc (pull towards uniform weights).
    pub regularisation: f64,
    /// Projected L-BFGS: iteration cap and projected-gradient tolerance.
    pub max_iters: usize,
    pub gtol: f64,
}

impl Default for LearnOptions {
    fn default() -> Self {
        LearnOptions {
            alpha: EstimateOptions::default().alpha,
            groups: None,
            regularisation: 1e-3,
            max_iters: 100,
            gtol: 1e-6,
        }
    }
}

/// Result of [`learn_weights`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LearnedWeights {
    /// The diagonal of D (length q, mean of the squares 1): `fmap::EstimateOptions::weights`.
    pub weights: Vec<f64>,
    /// `L` at uniform weights and at the learned ones (sum over pairs of `||C - C*||_F^2`).
    pub loss_uniform: f64,
    pub loss: f64,
    pub iterations: usize,
    pub evaluations: usize,
    /// Objective (module doc, 1 at uniform weights) after each accepted iterate.
    pub trace: Vec<f64>,
    pub stop: StopReason,
}

/// One row's share of [`loss_and_gradient`]: `|x_i - x*_i|^2`, its gradient terms (length q),
/// and `y_i . x_i` (the ridge term).
type RowTerms = (f64, Vec<f64>, f64);

/// `L(v) = sum_pairs ||C(v) - C*||_F^2` and `dL/dv` (module doc), `v = diag(D)^2 >= 0`
/// (length q). Pairs in turn, rows in parallel; polls `cancel` per pair.
pub fn loss_and_gradient(
    pairs: &[TrainingPair<'_>],
    v: &[f64],
    alpha: f64,
    cancel: &CancelToken,
) -> Result<(f64, Vec<f64>), LearnError> {
    let q = v.len();
    let mut loss = 0.0;
    let mut grad = vec![0.0; q];
    for (p, pair) in pairs.iter().enumerate() {
        cancel.check()?;
        pair.check(p, q)?;
        let (a_n, a_m) = (pair.a_source, pair.a_target);
        let (kn, km) = (a_n.nrows(), a_m.nrows());
        let ne = NormalEquations::new(a_n, a_m, pair.evals_source, pair.evals_target, v);
        let rows: Vec<Result<RowTerms, FmapError>> = (0..kn)
            .into_par_iter()
            .map(|i| {
                let l = ne.factor_row(i, alpha)?;
                let mut x = Mat::from_fn(km, 1, |j, _| ne.r[(j, i)]);
                solve_factored(l.as_ref(), x.as_mut());
                let mut y = Mat::from_fn(km, 1, |j, _| 2.0 * (x[(j, 0)] - pair.c_star[(i, j)]));
                let li: f64 = (0..km).map(|j| 0.25 * y[(j, 0)] * y[(j, 0)]).sum();
                solve_factored(l.as_ref(), y.as_mut());
                let gi: Vec<f64> = (0..q)
                    .map(|t| {
                        let (mut ya, mut xa) = (0.0, 0.0);
                        for j in 0..km {
                            ya += y[(j, 0)] * a_m[(j, t)];
                            xa += x[(j, 0)] * a_m[(j, t)];
                        }
                        ya * (a_n[(i, t)] - xa)
                    })
                    .collect();
                let yx: f64 = (0..km).map(|j| y[(j, 0)] * x[(j, 0)]).sum();
                Ok((li, gi, yx))
            })
            .collect();
        let mut yx_total = 0.0;
        for row in rows {
            let (li, gi, yx) = row.map_err(|source| LearnError::Fmap { pair: p, source })?;
            loss += li;
            yx_total += yx;
            for (g, x) in grad.iter_mut().zip(gi) {
                *g += x;
            }
        }
        // the ridge rho = 1e-12 tr(G) / k_M moves with v (unless clamped at MIN_POSITIVE)
        let trace: f64 = (0..km).map(|j| ne.g[(j, j)]).sum();
        if trace / km as f64 > f64::MIN_POSITIVE {
            for (t, g) in grad.iter_mut().enumerate() {
                let col: f64 = (0..km).map(|j| a_m[(j, t)] * a_m[(j, t)]).sum();
                *g -= yx_total * 1e-12 * col / km as f64;
            }
        }
    }
    Ok((loss, grad))
}

/// The group of every column (module doc), checked; `(groups, n_groups)`.
fn column_groups(q: usize, groups: Option<&[usize]>) -> Result<(Vec<usize>, usize), LearnError> {
    match groups {
        None => Ok(((0..q).collect(), q)),
        Some(g) if g.len() != q => Err(LearnError::InvalidOption(format!(
            "groups has {} entries for {q} descriptor columns",
            g.len()
        ))),
        Some(g) => {
            let n = g.iter().max().map_or(0, |m| m + 1);
            if let Some(e) = (0..n).find(|e| !g.contains(e)) {
                return Err(LearnError::InvalidOption(format!(
                    "group {e} has no descriptor column"
                )));
            }
            Ok((g.to_vec(), n))
        }
    }
}

/// Learn the descriptor weights (module doc) from `pairs` (at least one; all with the same q).
pub fn learn_weights(
    pairs: &[TrainingPair<'_>],
    opts: &LearnOptions,
    cancel: &CancelToken,
) -> Result<LearnedWeights, LearnError> {
    let first = pairs.first().ok_or(LearnError::NoPairs)?;
    let q = first.a_source.ncols();
    if !(opts.alpha.is_finite() && opts.alpha >= 0.0) {
        return Err(LearnError::InvalidOption(format!(
            "alpha must be finite and >= 0, got {}",
            opts.alpha
        )));
    }
    if !(opts.regularisation.is_finite() && opts.regularisation >= 0.0) {
        return Err(LearnError::InvalidOption(format!(
            "regularisation must be finite and >= 0, got {}",
            opts.regularisation
        )));
    }
    let (groups, n_groups) = column_groups(q, opts.groups.as_deref())?;
    let count: Vec<f64> = (0..n_groups)
        .map(|e| groups.iter().filter(|&&g| g == e).count() as f64)
        .collect();
    let (loss_uniform, _) = loss_and_gradient(pairs, &vec![1.0; q], opts.alpha, cancel)?;
    let l0 = loss_uniform.max(f64::MIN_POSITIVE);
    let reg = opts.regularisation;
    let qf = q as f64;
    // v(u)_t = u_g(t) / mbar, mbar = mean_t u_g(t)
    let to_v = |u: &[f64]| -> Option<Vec<f64>> {
        let mbar = groups.iter().map(|&g| u[g]).sum::<f64>() / qf;
        (mbar > 0.0 && mbar.is_finite()).then(|| groups.iter().map(|&g| u[g] / mbar).collect())
    };
    let objective = |u: &[f64]| -> Result<(f64, Vec<f64>), LearnError> {
        let Some(v) = to_v(u) else {
            return Ok((f64::INFINITY, vec![0.0; u.len()]));
        };
        let (l, gl) = loss_and_gradient(pairs, &v, opts.alpha, cancel)?;
        let f = l / l0 + reg * v.iter().map(|x| (x - 1.0).powi(2)).sum::<f64>() / qf;
        let h: Vec<f64> = gl
            .iter()
            .zip(&v)
            .map(|(g, x)| g / l0 + 2.0 * reg * (x - 1.0) / qf)
            .collect();
        let mbar = groups.iter().map(|&g| u[g]).sum::<f64>() / qf;
        let hv: f64 = h.iter().zip(&v).map(|(a, b)| a * b).sum();
        let mut gu = vec![0.0; u.len()];
        for (t, &g) in groups.iter().enumerate() {
            gu[g] += h[t];
        }
        for (e, x) in gu.iter_mut().enumerate() {
            *x = (*x - count[e] / qf * hv) / mbar;
        }
        Ok((f, gu))
    };
    let lopts = LbfgsOptions {
        max_iters: opts.max_iters,
        gtol: opts.gtol,
        ..Default::default()
    };
    let r = minimize_bounded(
        objective,
        &vec![1.0; n_groups],
        &vec![0.0; n_groups],
        &lopts,
        &|| cancel.is_canceled(),
    )?;
    if r.stop == StopReason::Canceled {
        return Err(Canceled.into());
    }
    let v = to_v(&r.x).ok_or_else(|| LearnError::InvalidOption("all weights vanished".into()))?;
    let (loss, _) = loss_and_gradient(pairs, &v, opts.alpha, cancel)?;
    Ok(LearnedWeights {
        weights: v.iter().map(|x| x.sqrt()).collect(),
        loss_uniform,
        loss,
        iterations: r.iterations,
        evaluations: r.evaluations,
        trace: r.trace,
        stop: r.stop,
    })
}

/// `C_i(D)` of every pair by the weighted Eq. (1) (`fmap::estimate`; `weights` = diag(D),
/// `None` = uniform).
pub fn fit_pairs(
    pairs: &[TrainingPair<'_>],
    weights: Option<&[f64]>,
    alpha: f64,
    cancel: &CancelToken,
) -> Result<Vec<Mat<f64>>, LearnError> {
    let opts = EstimateOptions {
        alpha,
        weights: weights.map(<[f64]>::to_vec),
    };
    pairs
        .iter()
        .enumerate()
        .map(|(p, pair)| {
            estimate(
                pair.a_source,
                pair.a_target,
                pair.evals_source,
                pair.evals_target,
                &opts,
                cancel,
            )
            .map(|(c, _)| c)
            .map_err(|source| match source {
                FmapError::Canceled(c) => LearnError::Canceled(c),
                source => LearnError::Fmap { pair: p, source },
            })
        })
        .collect()
}

/// `||C_i - C*_i||_F` of every pair (`fits` from [`fit_pairs`]).
pub fn fmap_errors(pairs: &[TrainingPair<'_>], fits: &[Mat<f64>]) -> Vec<f64> {
    pairs
        .iter()
        .zip(fits)
        .map(|(pair, c)| {
            let mut s = 0.0;
            for j in 0..c.ncols() {
                for i in 0..c.nrows() {
                    s += (c[(i, j)] - pair.c_star[(i, j)]).powi(2);
                }
            }
            s.sqrt()
        })
        .collect()
}

/// The learned subspace (module doc): `Y_p` (k_M x p, orthonormal columns) and the p smallest
/// eigenvalues of `S = sum_i E_i^T E_i`, `E_i = C_i - C*_i` (all pairs with the same k_M).
pub fn learn_subspace(
    pairs: &[TrainingPair<'_>],
    fits: &[Mat<f64>],
    p: usize,
) -> Result<(Mat<f64>, Vec<f64>), LearnError> {
    let first = pairs.first().ok_or(LearnError::NoPairs)?;
    let km = first.c_star.ncols();
    if p == 0 || p > km {
        return Err(LearnError::InvalidOption(format!(
            "p = {p} is outside 1..={km}"
        )));
    }
    let mut s = Mat::<f64>::zeros(km, km);
    for (i, (pair, c)) in pairs.iter().zip(fits).enumerate() {
        if c.ncols() != km || pair.c_star.ncols() != km || c.nrows() != pair.c_star.nrows() {
            return Err(LearnError::Shape {
                pair: i,
                reason: format!("k_M = {} differs from the first pair's {km}", c.ncols()),
            });
        }
        let e = Mat::from_fn(c.nrows(), km, |a, b| c[(a, b)] - pair.c_star[(a, b)]);
        s += e.transpose() * &e;
    }
    let (evals, evecs) = crate::linalg::symmetric_evd(s.as_ref())
        .map_err(|e| LearnError::Eigen(format!("{e:?}")))?;
    Ok((evecs.subcols(0, p).to_owned(), evals[..p].to_vec()))
}

#[cfg(test)]
mod tests;
