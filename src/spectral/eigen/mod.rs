//! Sparse generalized symmetric eigensolver for `L x = lambda A x`: the k smallest pairs.
//!
//! # Method
//! Shift-invert **block Lanczos** (Krylov-Schur style thick restart) on the sparse Cholesky
//! factor of `K = L - sigma A` (`sigma < 0`, see [`EigenOptions::shift`]), in the symmetric
//! form `M = A^{1/2} K^{-1} A^{1/2}` (so all orthogonality is Euclidean in `u = A^{1/2} x`, i.e.
//! A-orthogonality of `x`). The eigenvalues of `M` are `theta = 1 / (lambda - sigma)`; the
//! largest `theta` are the smallest `lambda`.
//! - **Kernel deflation.** The kernel of `L` is known exactly: the indicator of every connected
//!   component (`L 1_c = 0`). Those `c` pairs are set analytically (`lambda = 0`,
//!   `x = 1_c / sqrt(area_c)`, components ordered by their smallest vertex id) and every Krylov
//!   block is orthogonalised against them, so the solver only looks for the `k - c` others.
//!   This is what makes a shift close to 0 harmless (NOTES-numerics: the pitfall of
//!   `sigma = -1e-8`) and gives several zero eigenvalues for several components.
//! - **Start block**: fixed pseudo-random entries (SplitMix64 of the seed, row and column), so the
//!   run is deterministic.
//! - **Full reorthogonalisation**: each new block is orthogonalised against the whole basis by
//!   classical block Gram-Schmidt done twice (CGS2, GEMMs), then orthonormalised
//!   within the block by Cholesky-QR done twice (falling back to modified Gram-Schmidt with
//!   random replacement of deficient columns when the block is nearly rank deficient).
//! - **Rayleigh-Ritz** on the projected matrix `H = V^T M V` every few blocks and whenever the
//!   basis is full. A Ritz pair `(theta, y = V s)` is converged when its residual estimate
//!   `||M y - theta y|| = ||B s||` (B: coupling of the last block) is below `tol * theta`.
//!   When the basis is full, it is restarted with the best Ritz vectors (thick restart: the
//!   converged ones are kept, i.e. locked in the basis, together with the most promising others).
//!
//! Small problems (the complement of the kernel too small for a Krylov basis) use the dense
//! reference solver [`compute_eigenbasis_dense`]; [`EigenMethod`] can force either.
//!
//! # Threads
//! [`EigenOptions::threads`] is the caller's budget (the CLI's `--threads`, the service's
//! threads per job); nothing here reads the environment. With `t > 1` threads the block solves
//! with the factor run `t` groups of columns at once, and every product against the basis
//! (Gram-Schmidt, Cholesky-QR, Ritz vectors, restarts, the basis convention and the checks)
//! splits its output into `t` panels, on the current rayon pool. Each product entry keeps the
//! arithmetic of the sequential call (tested), and each solved column nearly so, so **the basis
//! does not depend on the thread count beyond rounding, with the same signs**: on the tests'
//! meshes and on SCAPE mesh000 (12.5k vertices) it is bit-identical for 1, 2 and 3 threads; on
//! mesh000 subdivided once (50k) 1 and 2 threads give eigenvalues equal to 2e-14 (relative) and
//! eigenvectors equal to 6e-12 (A-norm of the difference of unit vectors), signs equal (the
//! cause of the last bits is not isolated; faer chooses its small-product kernels by size). The
//! test checks 1e-13 / 1e-10 and the signs. The small dense eigensolves of Rayleigh-Ritz stay
//! sequential.
//!
//! # Sign and basis convention (deterministic output)
//! Let `w_1, w_2, ...` be fixed probe functions, `w_j(i) = u(i, j)` uniform in `[-1, 1]` from a
//! SplitMix64 hash of the vertex id `i` and probe index `j` (independent of the machine).
//! Eigenvalues are grouped into clusters of consecutive values with relative gap
//! `<= cluster_tol` (default `1e-8`). Within a cluster of size `d` (`d = 1` for simple
//! eigenvalues) the basis `y_1..y_d` is the one with `Y^T A W` upper triangular with positive
//! diagonal (`W = [w_1..w_d]`): `y_j` is A-orthogonal to `w_1..w_{j-1}` and `<y_j, w_j>_A > 0`.
//! For a simple eigenvalue this is just the sign rule `sum_i A_i x_i w_1(i) > 0`. The result is
//! independent of the rotation the solver happened to produce inside a degenerate eigenspace.
//! The kernel vectors are the normalised component indicators (positive). Caveat: if the cut at
//! `k` falls inside a degenerate eigenspace, the last cluster is only a subset of that space
//! and not unique ([`EigenStats::cut_in_cluster`] reports it).
//!
//! # Layout
//! This file: options, errors, statistics, the entry points, kernel deflation, the checks
//! (orthonormality, residuals) and the dense reference; `lanczos.rs`: the block Lanczos loop
//! and its orthogonalisation; `canonical.rs`: probes, clusters and the basis convention. The
//! dense kernels (Cholesky-QR, symmetric EVD) and the RNG are in [`crate::linalg`].

use super::basis::{Eigenbasis, EigenbasisKey};
use super::operators::{cotangent_stiffness, lumped_mass};
use crate::cancel::{CancelToken, Canceled};
use crate::linalg::{SparseLlt, combine, csc_view, matmul_par, symmetric_evd};
use crate::mesh::Mesh;
use canonical::canonicalize;
use faer::sparse::SparseColMatRef;
use faer::{Accum, Mat, MatRef, Par};
use lanczos::{LanczosSetup, block_lanczos};
use rayon::prelude::*;
use sprs::CsMat;
use std::time::Instant;

mod canonical;
pub(crate) mod lanczos;

pub(crate) use canonical::canonicalize as canonicalize_columns;
pub use canonical::probe;

/// Which eigensolver [`compute_eigenbasis`] uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum EigenMethod {
    /// Sparse shift-invert block Lanczos, dense only when the mesh is too small for it.
    #[default]
    Auto,
    /// Always the sparse solver (error if the mesh is too small).
    Sparse,
    /// Dense reference solver (O(n^3): small meshes only).
    Dense,
}

/// Options of [`compute_eigenbasis`].
#[derive(Clone, Debug)]
pub struct EigenOptions {
    /// Convergence: relative residual of the shift-invert operator, `||M y - theta y|| <= tol *
    /// theta`. Eigenvalue errors are of order `tol^2` relative.
    pub tol: f64,
    /// Shift `sigma` (< 0) of `K = L - sigma A`; `None`: `-0.1 * 4 pi / area` (a tenth of the
    /// first eigenvalue of a round sphere of the same area, so it scales as `1 / length^2`).
    pub shift: Option<f64>,
    /// Lanczos block size; 0 = automatic (8 below k = 40, else 12).
    pub block_size: usize,
    /// Largest Krylov basis (columns) before a restart; 0 = automatic (about `2 k`).
    pub max_subspace: usize,
    /// Restarts allowed before giving up with [`SpectralError::NoConvergence`].
    pub max_restarts: usize,
    /// Seed of the start block.
    pub seed: u64,
    /// Relative gap under which consecutive eigenvalues are treated as one eigenspace for the
    /// basis convention (module doc).
    pub cluster_tol: f64,
    pub method: EigenMethod,
    /// Thread budget (module doc, "Threads"): 1 runs every kernel sequentially (`Par::Seq`);
    /// `t > 1` uses up to `t` threads of the current rayon pool. 0 counts as 1. The result does
    /// not depend on it beyond rounding (module doc), and the basis's cache key not at all.
    pub threads: usize,
}

impl EigenOptions {
    /// The `Par` of [`Self::threads`].
    pub fn par(&self) -> Par {
        match std::num::NonZeroUsize::new(self.threads) {
            Some(t) if t.get() > 1 => Par::Rayon(t),
            _ => Par::Seq,
        }
    }
}

impl Default for EigenOptions {
    fn default() -> Self {
        EigenOptions {
            tol: 1e-10,
            shift: None,
            block_size: 0,
            max_subspace: 0,
            max_restarts: 60,
            seed: 0x5eed_f10e_0000_0001,
            cluster_tol: 1e-8,
            method: EigenMethod::Auto,
            threads: 1,
        }
    }
}

/// Eigensolver failures.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SpectralError {
    #[error("requested k = {k} eigenpairs but the mesh has only {n} vertices")]
    TooManyEigenpairs { k: usize, n: usize },
    #[error("mass matrix entry of vertex {vertex} is not positive ({value})")]
    NonPositiveMass { vertex: usize, value: f64 },
    #[error("factorisation of L + sigma A failed: {0}")]
    Factorization(String),
    #[error("eigensolver did not converge: {0}")]
    NoConvergence(String),
    #[error(transparent)]
    Canceled(#[from] Canceled),
}

/// Identifier of the operator pair (cotangent stiffness, lumped barycentric mass).
pub const OPERATOR_ID: &str = "cotan-lumped-v1";

/// What the solver did, with timings in seconds.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct EigenStats {
    /// `"sparse-block-lanczos"` or `"dense"`.
    pub method: String,
    pub sigma: f64,
    pub components: usize,
    pub block_size: usize,
    pub max_subspace: usize,
    /// Number of blocks the operator `K^{-1} A` was applied to.
    pub block_applications: usize,
    pub restarts: usize,
    pub rayleigh_ritz: usize,
    /// Full Gram-Schmidt passes (GEMM pairs against the whole basis) over all blocks.
    pub full_passes: usize,
    /// Blocks that needed the robust (Gram-Schmidt with replacement) orthonormalisation.
    pub robust_blocks: usize,
    /// Stored values of the Cholesky factor.
    pub factor_nnz: usize,
    /// `max |Phi^T A Phi - I|`.
    pub orthonormality_error: f64,
    /// Largest `||L x - lambda A x|| / ||A x||`.
    pub max_residual: f64,
    /// The k-th eigenvalue seems to belong to an eigenspace that continues past k.
    pub cut_in_cluster: bool,
    pub assemble_s: f64,
    pub factor_s: f64,
    /// Inside `solve_s`: applying `K^{-1}` (triangular solves), orthogonalisation,
    /// Rayleigh-Ritz + restarts.
    pub op_s: f64,
    pub orth_s: f64,
    pub rr_s: f64,
    pub solve_s: f64,
    pub postprocess_s: f64,
}

/// The k smallest eigenpairs of the cotangent Laplacian of `mesh` (module doc for the method
/// and the sign convention). When `cancel` is raised the solver stops at the next block and
/// returns [`SpectralError::Canceled`].
pub fn compute_eigenbasis(
    mesh: &Mesh,
    k: usize,
    opts: &EigenOptions,
    cancel: &CancelToken,
) -> Result<Eigenbasis, SpectralError> {
    compute_eigenbasis_stats(mesh, k, opts, cancel).map(|(b, _)| b)
}

/// The dense reference solver (`O(n^3)` time, `O(n^2)` memory; small meshes and tests only),
/// with the same kernel handling and basis convention as the sparse solver.
pub fn compute_eigenbasis_dense(mesh: &Mesh, k: usize) -> Result<Eigenbasis, SpectralError> {
    let opts = EigenOptions {
        method: EigenMethod::Dense,
        ..EigenOptions::default()
    };
    compute_eigenbasis(mesh, k, &opts, &CancelToken::never())
}

/// [`compute_eigenbasis`] returning solver statistics and timings as well.
pub fn compute_eigenbasis_stats(
    mesh: &Mesh,
    k: usize,
    opts: &EigenOptions,
    cancel: &CancelToken,
) -> Result<(Eigenbasis, EigenStats), SpectralError> {
    let n = mesh.n_vertices();
    if k > n {
        return Err(SpectralError::TooManyEigenpairs { k, n });
    }
    let t0 = Instant::now();
    let mass = lumped_mass(mesh);
    for (i, &a) in mass.iter().enumerate() {
        if !(a.is_finite() && a > 0.0) {
            return Err(SpectralError::NonPositiveMass {
                vertex: i,
                value: a,
            });
        }
    }
    let l = cotangent_stiffness(mesh);
    let (comp, c) = components(mesh);
    let assemble_s = t0.elapsed().as_secs_f64();
    let area: f64 = mass.iter().sum();
    let sigma = opts
        .shift
        .unwrap_or(-0.1 * 4.0 * std::f64::consts::PI / area);
    let (evals, evecs, mut stats) = solve_generalized(&l, &mass, &comp, c, k, sigma, opts, cancel)?;
    stats.assemble_s = assemble_s;
    let key = EigenbasisKey {
        mesh_hash: mesh.content_hash(),
        k,
        operator: OPERATOR_ID.to_string(),
    };
    let max_residual = stats.max_residual;
    Ok((
        Eigenbasis {
            evals,
            evecs,
            mass,
            max_residual,
            key,
        },
        stats,
    ))
}

/// Connected components of the vertex graph: a component id per vertex, numbered in the order
/// of their smallest vertex id, and the count. Vertices in no face are their own component.
pub fn components(mesh: &Mesh) -> (Vec<usize>, usize) {
    crate::linalg::vertex_components(mesh.n_vertices(), &mesh.faces)
}

/// The k smallest eigenpairs of `L x = lambda A x` for assembled `L` (n x n, PSD, kernel spanned
/// by the component indicators given by `comp`, `c` components) and lumped `mass`: eigenvalues
/// ascending, eigenvectors (n x k) A-orthonormal, in the convention of the module doc.
#[allow(clippy::too_many_arguments)]
pub fn solve_generalized(
    l: &CsMat<f64>,
    mass: &[f64],
    comp: &[usize],
    c: usize,
    k: usize,
    sigma: f64,
    opts: &EigenOptions,
    cancel: &CancelToken,
) -> Result<(Vec<f64>, Mat<f64>, EigenStats), SpectralError> {
    let n = mass.len();
    if k > n {
        return Err(SpectralError::TooManyEigenpairs { k, n });
    }
    if !(sigma < 0.0 && sigma.is_finite()) {
        return Err(SpectralError::Factorization(format!(
            "shift sigma = {sigma} must be negative and finite"
        )));
    }
    let mut stats = EigenStats {
        sigma,
        components: c,
        ..EigenStats::default()
    };
    let par = opts.par();
    let sqrt_a: Vec<f64> = mass.iter().map(|a| a.sqrt()).collect();
    // Kernel basis in u = A^{1/2} x coordinates: sqrt(a_i) / sqrt(area_c) on component c.
    let mut comp_area = vec![0.0; c];
    for (i, &ci) in comp.iter().enumerate() {
        comp_area[ci] += mass[i];
    }
    let z = Mat::from_fn(n, c, |i, j| {
        if comp[i] == j {
            sqrt_a[i] / comp_area[j].sqrt()
        } else {
            0.0
        }
    });
    let nk = k.min(c);
    let nw = k - nk;

    cancel.check()?;

    // Wanted pairs of the complement, as (lambda ascending, u vectors n x nw).
    let (lam_w, u_w) = if nw == 0 {
        stats.method = "kernel-only".into();
        (Vec::new(), Mat::<f64>::zeros(n, 0))
    } else {
        let b = if opts.block_size > 0 {
            opts.block_size
        } else if nw < 40 {
            8
        } else {
            12
        };
        let mut m_max = if opts.max_subspace > 0 {
            opts.max_subspace
        } else {
            (2 * nw).max(nw + 4 * b)
        };
        m_max = m_max.div_ceil(b) * b;
        let dim = n - c; // dimension of the complement
        let fits = m_max + b <= dim;
        let use_dense = match opts.method {
            EigenMethod::Dense => true,
            EigenMethod::Sparse => false,
            EigenMethod::Auto => !fits,
        };
        if use_dense {
            stats.method = "dense".into();
            let t = Instant::now();
            let lv = csc_view(l).map_err(|e| SpectralError::Factorization(e.to_string()))?;
            let r = dense_complement(lv, &sqrt_a, z.as_ref(), nw)?;
            stats.solve_s = t.elapsed().as_secs_f64();
            r
        } else {
            if !fits {
                // shrink the basis to what the space allows
                m_max = ((dim.saturating_sub(b)) / b) * b;
                if m_max < nw + 2 * b {
                    return Err(SpectralError::NoConvergence(format!(
                        "mesh too small for the sparse solver ({n} vertices, k = {k}); use the dense method"
                    )));
                }
            }
            stats.method = "sparse-block-lanczos".into();
            stats.block_size = b;
            stats.max_subspace = m_max;
            let t = Instant::now();
            let kmat = combine(l, 1.0, mass, -sigma)
                .map_err(|e| SpectralError::Factorization(e.to_string()))?;
            let llt =
                SparseLlt::new(&kmat).map_err(|e| SpectralError::Factorization(e.to_string()))?;
            drop(kmat);
            stats.factor_nnz = llt.factor_nnz();
            stats.factor_s = t.elapsed().as_secs_f64();
            cancel.check()?;
            let t = Instant::now();
            // M u = A^{1/2} K^{-1} A^{1/2} u
            let apply = |mut w: faer::MatMut<'_, f64>| {
                for j in 0..w.ncols() {
                    for (i, s) in sqrt_a.iter().enumerate() {
                        w[(i, j)] *= s;
                    }
                }
                llt.solve_in_place_par(w.as_mut(), par);
                for j in 0..w.ncols() {
                    for (i, s) in sqrt_a.iter().enumerate() {
                        w[(i, j)] *= s;
                    }
                }
            };
            let lz = LanczosSetup {
                n,
                apply: &apply,
                z: z.as_ref(),
                nw,
                b,
                m_max,
                tol: opts.tol,
                max_restarts: opts.max_restarts,
                seed: opts.seed,
                cluster_tol: opts.cluster_tol,
                par,
            };
            let (theta, u, cut) = block_lanczos(&lz, cancel, &mut stats)?;
            stats.cut_in_cluster = cut;
            stats.solve_s = t.elapsed().as_secs_f64();
            let lam: Vec<f64> = theta.iter().map(|t| sigma + 1.0 / t).collect();
            (lam, u)
        }
    };
    cancel.check()?;

    // Assemble [kernel | wanted], back to x = A^{-1/2} u, canonical basis, checks.
    let t = Instant::now();
    let mut evals = vec![0.0; nk];
    evals.extend_from_slice(&lam_w);
    let mut evecs = Mat::from_fn(n, k, |i, j| {
        let u = if j < nk { z[(i, j)] } else { u_w[(i, j - nk)] };
        u / sqrt_a[i]
    });
    drop(u_w);
    canonicalize(&mut evecs, &evals, mass, nk, opts.cluster_tol, par);
    stats.orthonormality_error = orthonormality_error(evecs.as_ref(), mass, par);
    stats.max_residual = residuals(l, mass, &evals, evecs.as_ref(), par)
        .map_err(|e| SpectralError::Factorization(e.to_string()))?
        .into_iter()
        .fold(0.0, f64::max);
    stats.postprocess_s = t.elapsed().as_secs_f64();
    Ok((evals, evecs, stats))
}

/// `max |Phi^T A Phi - I|` (entrywise); `par`: thread budget of the product.
pub fn orthonormality_error(phi: MatRef<'_, f64>, mass: &[f64], par: Par) -> f64 {
    let k = phi.ncols();
    let aphi = Mat::from_fn(phi.nrows(), k, |i, j| mass[i] * phi[(i, j)]);
    let mut g = Mat::<f64>::zeros(k, k);
    matmul_par(
        g.as_mut(),
        Accum::Replace,
        phi.transpose(),
        aphi.as_ref(),
        1.0,
        par,
    );
    let mut e: f64 = 0.0;
    for j in 0..k {
        for i in 0..k {
            let d = if i == j { 1.0 } else { 0.0 };
            e = e.max((g[(i, j)] - d).abs());
        }
    }
    e
}

/// Relative residuals `||L x_j - lambda_j A x_j|| / ||A x_j||` (Euclidean norms), one per pair
/// (`L` in CSC storage); `par`: thread budget (groups of columns of `L Phi` at once).
pub fn residuals(
    l: &CsMat<f64>,
    mass: &[f64],
    evals: &[f64],
    phi: MatRef<'_, f64>,
    par: Par,
) -> Result<Vec<f64>, crate::linalg::FactorError> {
    let (n, k) = (phi.nrows(), phi.ncols());
    let lv = csc_view(l)?;
    let mut lx = Mat::<f64>::zeros(n, k);
    let t = par.degree().max(1);
    let groups: Vec<(usize, usize)> = (0..t)
        .map(|g| (g * k / t, (g + 1) * k / t))
        .filter(|(a, b)| b > a)
        .collect();
    let parts: Vec<Mat<f64>> = groups
        .par_iter()
        .map(|&(a, b)| {
            let mut part = Mat::<f64>::zeros(n, b - a);
            faer::sparse::linalg::matmul::sparse_dense_matmul(
                part.as_mut(),
                Accum::Replace,
                lv,
                phi.subcols(a, b - a),
                1.0,
                Par::Seq,
            );
            part
        })
        .collect();
    for (&(a, b), part) in groups.iter().zip(&parts) {
        lx.subcols_mut(a, b - a).copy_from(part);
    }
    Ok((0..k)
        .map(|j| {
            let (mut r2, mut a2) = (0.0, 0.0);
            for i in 0..n {
                let ax = mass[i] * phi[(i, j)];
                let r = lx[(i, j)] - evals[j] * ax;
                r2 += r * r;
                a2 += ax * ax;
            }
            if a2 > 0.0 {
                (r2 / a2).sqrt()
            } else {
                f64::INFINITY
            }
        })
        .collect())
}

/// Dense reference on the complement of the kernel: the `nw` pairs after the `c` zero ones of
/// `S^{-1} L S^{-1}` (`S = A^{1/2}`), as (lambda ascending, u vectors n x nw).
fn dense_complement(
    l: SparseColMatRef<'_, usize, f64>,
    sqrt_a: &[f64],
    z: MatRef<'_, f64>,
    nw: usize,
) -> Result<(Vec<f64>, Mat<f64>), SpectralError> {
    let n = sqrt_a.len();
    let c = z.ncols();
    let ld = l.to_dense();
    // S^{-1} L S^{-1}: its kernel is spanned by Z; the complement's pairs come after the c
    // (numerically) zero eigenvalues.
    let m = Mat::from_fn(n, n, |i, j| ld[(i, j)] / (sqrt_a[i] * sqrt_a[j]));
    drop(ld);
    let (all_evals, u) = symmetric_evd(m.as_ref())
        .map_err(|e| SpectralError::NoConvergence(format!("dense eigensolver: {e:?}")))?;
    let evals: Vec<f64> = all_evals[c..c + nw].to_vec();
    Ok((evals, u.subcols(c, nw).to_owned()))
}

#[cfg(test)]
mod tests;
