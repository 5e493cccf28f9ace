//! Spectral descriptors on plain arrays: Heat Kernel Signature (Sun, Ovsjanikov, Guibas 2009),
//! Wave Kernel Signature (Aubry, Schlickewei, Cremers 2011), and heat diffusion of functions.
//!
//! All kernels take the eigenvalues `evals` (length k, ascending, PSD convention of
//! [`crate::spectral`]) and eigenvectors `evecs` (n x k, A-orthonormal). Eigenpairs whose eigenvalue
//! is numerically zero (`lambda <= 1e-8 * lambda_max`, the constants) are kept in the HKS sum and
//! dropped from the WKS (their log-energy is -inf).

use faer::{Accum, Mat, MatRef, Par};

/// Relative threshold under which an eigenvalue counts as zero.
pub const ZERO_EIGENVALUE_REL: f64 = 1e-8;

/// Index of the first eigenvalue that is not numerically zero, and the largest eigenvalue.
/// `None` when fewer than two non-zero eigenvalues exist.
pub fn spectral_range(evals: &[f64]) -> Option<(f64, f64)> {
    let max = evals.iter().fold(0.0f64, |m, &l| m.max(l.abs()));
    if max.is_nan() || max <= 0.0 || !max.is_finite() {
        return None;
    }
    let mut nz = evals
        .iter()
        .map(|l| l.abs())
        .filter(|&l| l > ZERO_EIGENVALUE_REL * max);
    let first = nz.next()?;
    nz.next()?;
    Some((first, max))
}

/// `count` HKS times log-spaced in `[4 ln 10 / lambda_max, 4 ln 10 / lambda_1]` (Sun et al. 2009;
/// `lambda_1` = the smallest non-zero eigenvalue). Empty when the spectrum has fewer than two
/// non-zero eigenvalues.
pub fn hks_times(evals: &[f64], count: usize) -> Vec<f64> {
    let Some((l1, lmax)) = spectral_range(evals) else {
        return Vec::new();
    };
    let c = 4.0 * std::f64::consts::LN_10;
    geomspace(c / lmax, c / l1, count)
}

/// `count` values geometrically spaced from `a` to `b` (both included; `[a]` when count is 1).
pub fn geomspace(a: f64, b: f64, count: usize) -> Vec<f64> {
    match count {
        0 => Vec::new(),
        1 => vec![a],
        _ => (0..count)
            .map(|i| {
                let s = i as f64 / (count - 1) as f64;
                (a.ln() * (1.0 - s) + b.ln() * s).exp()
            })
            .collect(),
    }
}

/// Heat Kernel Signature, scaled: `HKS(x, t) = sum_j e^{-lambda_j t} phi_j(x)^2 / sum_j e^{-lambda_j t}`.
/// Returns n x len(times). (The scaling by the heat trace makes the columns comparable across t.)
pub fn hks(evals: &[f64], evecs: MatRef<'_, f64>, times: &[f64]) -> Mat<f64> {
    squared_evecs_times(evecs, &hks_weights(evals, times))
}

/// HKS weights: row c is `e^{-lambda_j t_c} / sum_j e^{-lambda_j t_c}` (see [`hks`]).
pub fn hks_weights(evals: &[f64], times: &[f64]) -> Vec<Vec<f64>> {
    times
        .iter()
        .map(|&t| {
            let w: Vec<f64> = evals.iter().map(|&l| (-l.abs() * t).exp()).collect();
            let s: f64 = w.iter().sum();
            w.into_iter().map(|x| x / s).collect()
        })
        .collect()
}

/// WKS energies for one variance: `count` log-energies evenly spaced in
/// `[ln lambda_1 + 2 sigma, ln lambda_max - 2 sigma]` with `sigma = sigma_factor * (ln lambda_max -
/// ln lambda_1)`. Returns `(energies, sigma)`; empty when the spectrum is too short.
/// (pyFM / Aubry et al. use `sigma = 7 (e_max - e_min) / N`; with N = 100, `sigma_factor = 0.07`.)
pub fn wks_energies(evals: &[f64], count: usize, sigma_factor: f64) -> (Vec<f64>, f64) {
    let Some((l1, lmax)) = spectral_range(evals) else {
        return (Vec::new(), 0.0);
    };
    let (e_min, e_max) = (l1.ln(), lmax.ln());
    let sigma = sigma_factor * (e_max - e_min);
    let (a, b) = (e_min + 2.0 * sigma, e_max - 2.0 * sigma);
    let (a, b) = if a < b {
        (a, b)
    } else {
        (0.5 * (a + b), 0.5 * (a + b))
    };
    let e = match count {
        0 => Vec::new(),
        1 => vec![0.5 * (a + b)],
        _ => (0..count)
            .map(|i| a + (b - a) * i as f64 / (count - 1) as f64)
            .collect(),
    };
    (e, sigma)
}

/// Wave Kernel Signature, scaled: `WKS(x, e) = sum_j w_j(e) phi_j(x)^2 / sum_j w_j(e)` with
/// `w_j(e) = exp(-(e - ln lambda_j)^2 / (2 sigma^2))`, over the non-zero eigenvalues.
/// Returns n x len(energies).
pub fn wks(evals: &[f64], evecs: MatRef<'_, f64>, energies: &[f64], sigma: f64) -> Mat<f64> {
    squared_evecs_times(evecs, &wks_weights(evals, energies, sigma))
}

/// WKS weights: row c is `w_j(e_c) / sum_j w_j(e_c)` (see [`wks`]).
pub fn wks_weights(evals: &[f64], energies: &[f64], sigma: f64) -> Vec<Vec<f64>> {
    let max = evals.iter().fold(0.0f64, |m, &l| m.max(l.abs()));
    energies
        .iter()
        .map(|&e| {
            let w: Vec<f64> = evals
                .iter()
                .map(|&l| {
                    let l = l.abs();
                    if l > ZERO_EIGENVALUE_REL * max && sigma > 0.0 {
                        (-(e - l.ln()).powi(2) / (2.0 * sigma * sigma)).exp()
                    } else {
                        0.0
                    }
                })
                .collect();
            let s: f64 = w.iter().sum();
            if s > 0.0 {
                w.into_iter().map(|x| x / s).collect()
            } else {
                w
            }
        })
        .collect()
}

/// `(Phi ∘ Phi) W^T`: n x len(weights), column c = `sum_j weights[c][j] phi_j^2` (one GEMM).
pub fn squared_evecs_times(evecs: MatRef<'_, f64>, weights: &[Vec<f64>]) -> Mat<f64> {
    let (n, k) = (evecs.nrows(), evecs.ncols());
    let sq = Mat::from_fn(n, k, |i, j| evecs[(i, j)] * evecs[(i, j)]);
    let w = Mat::from_fn(k, weights.len(), |j, c| {
        weights[c].get(j).copied().unwrap_or(0.0)
    });
    let mut out = Mat::zeros(n, weights.len());
    faer::linalg::matmul::matmul(
        out.as_mut(),
        Accum::Replace,
        sq.as_ref(),
        w.as_ref(),
        1.0,
        Par::Seq,
    );
    out
}

/// Heat diffusion of functions in the truncated basis: for each time t (outer) and column c of
/// `f` (inner), the column `Phi diag(e^{-lambda t}) Phi^T A f_c`. `f` is n x b, `mass` the lumped
/// mass (length n); returns n x (b * len(times)), column index `t_index * b + c`. Time 0 gives the
/// projection of `f` onto the basis.
pub fn heat_diffuse(
    evals: &[f64],
    evecs: MatRef<'_, f64>,
    mass: &[f64],
    f: MatRef<'_, f64>,
    times: &[f64],
) -> Mat<f64> {
    let (n, k) = (evecs.nrows(), evecs.ncols());
    let b = f.ncols();
    let af = Mat::from_fn(n, b, |i, c| mass[i] * f[(i, c)]);
    let mut coef = Mat::zeros(k, b);
    faer::linalg::matmul::matmul(
        coef.as_mut(),
        Accum::Replace,
        evecs.transpose(),
        af.as_ref(),
        1.0,
        Par::Seq,
    );
    let scaled = Mat::from_fn(k, b * times.len(), |j, col| {
        let (ti, c) = (col / b.max(1), col % b.max(1));
        (-evals[j].abs() * times[ti]).exp() * coef[(j, c)]
    });
    let mut out = Mat::zeros(n, b * times.len());
    faer::linalg::matmul::matmul(
        out.as_mut(),
        Accum::Replace,
        evecs,
        scaled.as_ref(),
        1.0,
        Par::Seq,
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hks_of_a_constant_basis_is_its_square() {
        // One constant eigenfunction phi_0 = 1/sqrt(area): HKS = 1/area for every t.
        let evecs = Mat::from_fn(5, 1, |_, _| 0.5);
        let h = hks(&[0.0], evecs.as_ref(), &[0.1, 1.0]);
        for i in 0..5 {
            for c in 0..2 {
                assert!((h[(i, c)] - 0.25).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn time_and_energy_ranges_follow_the_spectrum() {
        let evals = [0.0, 1.0, 4.0, 9.0, 100.0];
        let t = hks_times(&evals, 3);
        let c = 4.0 * std::f64::consts::LN_10;
        assert!((t[0] - c / 100.0).abs() < 1e-12 && (t[2] - c).abs() < 1e-12);
        assert!((t[1] * t[1] - t[0] * t[2]).abs() < 1e-12);
        let (e, s) = wks_energies(&evals, 4, 0.05);
        assert!((s - 0.05 * 100f64.ln()).abs() < 1e-12);
        assert!((e[0] - 2.0 * s).abs() < 1e-12);
        assert!((e[3] - (100f64.ln() - 2.0 * s)).abs() < 1e-12);
        assert!(hks_times(&[0.0, 1.0], 3).is_empty());
    }
}
