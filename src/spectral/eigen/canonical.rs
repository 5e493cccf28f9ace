//! The sign and basis convention of the eigenbasis (module doc of [`super`]): fixed probe
//! functions, eigenvalue clusters, and the rotation within each cluster that makes
//! `Y^T A W` upper triangular with positive diagonal.

use crate::linalg::{hash_uniform, matmul_par};
use faer::{Accum, Mat, Par};

/// Seed of the probe functions of the basis convention (fixed forever: part of the output format).
const PROBE_SEED: u64 = 0x466c_6f77_6d61_7463; // "Flowmatc"

/// Probe function `w_j` at vertex `i` (module doc).
pub fn probe(i: usize, j: usize) -> f64 {
    hash_uniform(PROBE_SEED, i, j)
}

/// Clusters `[s, e)` of consecutive eigenvalues from `start` on, split where the relative gap
/// exceeds `tol`.
pub(super) fn clusters(evals: &[f64], start: usize, tol: f64) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut s = start;
    for j in start + 1..=evals.len() {
        let split = j == evals.len() || {
            let (a, b) = (evals[j - 1], evals[j]);
            (b - a).abs() > tol * a.abs().max(b.abs())
        };
        if split {
            out.push((s, j));
            s = j;
        }
    }
    out
}

/// Rotate each cluster of `phi`'s columns (from `start` on) to the basis convention; `par`:
/// thread budget of the products (bit-identical results for every value).
pub(crate) fn canonicalize(
    phi: &mut Mat<f64>,
    evals: &[f64],
    mass: &[f64],
    start: usize,
    tol: f64,
    par: Par,
) {
    let n = phi.nrows();
    for (s, e) in clusters(evals, start, tol) {
        let d = e - s;
        // G = Y^T A W (d x d)
        let w = Mat::from_fn(n, d, |i, j| mass[i] * probe(i, j));
        let mut g = Mat::<f64>::zeros(d, d);
        matmul_par(
            g.as_mut(),
            Accum::Replace,
            phi.subcols(s, d).transpose(),
            w.as_ref(),
            1.0,
            par,
        );
        // Q from modified Gram-Schmidt on the columns of G (G = Q R, R_jj > 0); new Y = Y Q.
        let mut q = g.clone();
        for j in 0..d {
            for _ in 0..2 {
                for i in 0..j {
                    let dot: f64 = (0..d).map(|r| q[(r, i)] * q[(r, j)]).sum();
                    for r in 0..d {
                        q[(r, j)] -= dot * q[(r, i)];
                    }
                }
            }
            let nrm: f64 = (0..d).map(|r| q[(r, j)] * q[(r, j)]).sum::<f64>().sqrt();
            if nrm > 0.0 {
                for r in 0..d {
                    q[(r, j)] /= nrm;
                }
            } else {
                // degenerate projection (probability zero): keep the solver's vector
                for r in 0..d {
                    q[(r, j)] = if r == j { 1.0 } else { 0.0 };
                }
            }
        }
        let mut y = Mat::<f64>::zeros(n, d);
        matmul_par(
            y.as_mut(),
            Accum::Replace,
            phi.subcols(s, d),
            q.as_ref(),
            1.0,
            par,
        );
        phi.subcols_mut(s, d).copy_from(&y);
    }
}
