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
//!   classical block Gram-Schmidt done twice (CGS2, GEMMs with `Par::Seq`), then orthonormalised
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

use super::basis::{Eigenbasis, EigenbasisKey};
use super::operators::{cotangent_stiffness, lumped_mass};
use crate::cancel::{CancelToken, Canceled};
use crate::linalg::{SparseLlt, combine};
use crate::mesh::Mesh;
use faer::linalg::matmul::matmul;
use faer::sparse::SparseColMat;
use faer::{Accum, Mat, MatMut, MatRef, Par};
use std::time::Instant;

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
    l: &SparseColMat<usize, f64>,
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
            let r = dense_complement(l, &sqrt_a, z.as_ref(), nw)?;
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
            let lz = LanczosSetup {
                llt: &llt,
                sqrt_a: &sqrt_a,
                z: z.as_ref(),
                nw,
                b,
                m_max,
                tol: opts.tol,
                max_restarts: opts.max_restarts,
                seed: opts.seed,
                cluster_tol: opts.cluster_tol,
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
    canonicalize(&mut evecs, &evals, mass, nk, opts.cluster_tol);
    stats.orthonormality_error = orthonormality_error(evecs.as_ref(), mass);
    stats.max_residual = residuals(l, mass, &evals, evecs.as_ref())
        .into_iter()
        .fold(0.0, f64::max);
    stats.postprocess_s = t.elapsed().as_secs_f64();
    Ok((evals, evecs, stats))
}

/// `max |Phi^T A Phi - I|` (entrywise).
pub fn orthonormality_error(phi: MatRef<'_, f64>, mass: &[f64]) -> f64 {
    let k = phi.ncols();
    let aphi = Mat::from_fn(phi.nrows(), k, |i, j| mass[i] * phi[(i, j)]);
    let mut g = Mat::<f64>::zeros(k, k);
    matmul(
        g.as_mut(),
        Accum::Replace,
        phi.transpose(),
        aphi.as_ref(),
        1.0,
        Par::Seq,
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

/// Relative residuals `||L x_j - lambda_j A x_j|| / ||A x_j||` (Euclidean norms), one per pair.
pub fn residuals(
    l: &SparseColMat<usize, f64>,
    mass: &[f64],
    evals: &[f64],
    phi: MatRef<'_, f64>,
) -> Vec<f64> {
    let (n, k) = (phi.nrows(), phi.ncols());
    let mut lx = Mat::<f64>::zeros(n, k);
    faer::sparse::linalg::matmul::sparse_dense_matmul(
        lx.as_mut(),
        Accum::Replace,
        l.as_ref(),
        phi,
        1.0,
        Par::Seq,
    );
    (0..k)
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
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Deterministic pseudo-random numbers.

#[inline]
fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// Uniform in [-1, 1), a pure function of (seed, i, j).
#[inline]
fn hash_uniform(seed: u64, i: usize, j: usize) -> f64 {
    let h = splitmix64(seed ^ splitmix64((i as u64) ^ splitmix64(j as u64 ^ 0xabcd_ef01)));
    ((h >> 11) as f64) * (2.0 / (1u64 << 53) as f64) - 1.0
}

/// Seed of the probe functions of the basis convention (fixed forever: part of the output format).
const PROBE_SEED: u64 = 0x466c_6f77_6d61_7463; // "Flowmatc"

/// Probe function `w_j` at vertex `i` (module doc).
pub fn probe(i: usize, j: usize) -> f64 {
    hash_uniform(PROBE_SEED, i, j)
}

// ---------------------------------------------------------------------------------------------
// Canonical basis within eigenvalue clusters.

fn clusters(evals: &[f64], start: usize, tol: f64) -> Vec<(usize, usize)> {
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

fn canonicalize(phi: &mut Mat<f64>, evals: &[f64], mass: &[f64], start: usize, tol: f64) {
    let n = phi.nrows();
    for (s, e) in clusters(evals, start, tol) {
        let d = e - s;
        // G = Y^T A W (d x d)
        let w = Mat::from_fn(n, d, |i, j| mass[i] * probe(i, j));
        let mut g = Mat::<f64>::zeros(d, d);
        matmul(
            g.as_mut(),
            Accum::Replace,
            phi.subcols(s, d).transpose(),
            w.as_ref(),
            1.0,
            Par::Seq,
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
        matmul(
            y.as_mut(),
            Accum::Replace,
            phi.subcols(s, d),
            q.as_ref(),
            1.0,
            Par::Seq,
        );
        phi.subcols_mut(s, d).copy_from(&y);
    }
}

// ---------------------------------------------------------------------------------------------
// Dense reference on the complement of the kernel.

fn dense_complement(
    l: &SparseColMat<usize, f64>,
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
    let (all_evals, u) = symmetric_evd(&m, "dense eigensolver")?;
    let evals: Vec<f64> = all_evals[c..c + nw].to_vec();
    Ok((evals, u.subcols(c, nw).to_owned()))
}

// ---------------------------------------------------------------------------------------------
// Block Lanczos with thick restart.

struct LanczosSetup<'a> {
    llt: &'a SparseLlt,
    sqrt_a: &'a [f64],
    /// Kernel basis (u coordinates), orthonormal.
    z: MatRef<'a, f64>,
    nw: usize,
    b: usize,
    m_max: usize,
    tol: f64,
    max_restarts: usize,
    seed: u64,
    cluster_tol: f64,
}

/// `w -= basis (basis^T w)` twice (CGS2); the coefficients are added to `coef` when given.
fn orth_against(basis: MatRef<'_, f64>, mut w: MatMut<'_, f64>, mut coef: Option<MatMut<'_, f64>>) {
    if basis.ncols() == 0 {
        return;
    }
    let mut c = Mat::<f64>::zeros(basis.ncols(), w.ncols());
    for _ in 0..2 {
        matmul(
            c.as_mut(),
            Accum::Replace,
            basis.transpose(),
            w.as_ref(),
            1.0,
            Par::Seq,
        );
        matmul(w.as_mut(), Accum::Add, basis, c.as_ref(), -1.0, Par::Seq);
        if let Some(cf) = coef.as_mut() {
            for j in 0..c.ncols() {
                for i in 0..c.nrows() {
                    cf[(i, j)] += c[(i, j)];
                }
            }
        }
    }
}

/// Orthogonalise `w` against `basis` (all columns), adding the coefficients to `coef`: one
/// classical Gram-Schmidt pass against the columns `local..` (in exact Lanczos arithmetic `w`
/// only has components there), then full passes against every column until no column lost
/// more than half its norm in the last pass (the "twice is enough" criterion of DGKS), at most
/// three. Returns the number of full passes.
fn orth_local_then_full(
    basis: MatRef<'_, f64>,
    local: usize,
    mut w: MatMut<'_, f64>,
    mut coef: MatMut<'_, f64>,
) -> usize {
    let m = basis.ncols();
    let b = w.ncols();
    if m == 0 {
        return 0;
    }
    fn pass(
        basis: MatRef<'_, f64>,
        cols: usize,
        w: &mut MatMut<'_, f64>,
        coef: &mut MatMut<'_, f64>,
    ) {
        let (m, b) = (basis.ncols(), w.ncols());
        let sub = basis.subcols(cols, m - cols);
        let mut cf = Mat::<f64>::zeros(m - cols, b);
        matmul(
            cf.as_mut(),
            Accum::Replace,
            sub.transpose(),
            w.as_ref(),
            1.0,
            Par::Seq,
        );
        matmul(w.as_mut(), Accum::Add, sub, cf.as_ref(), -1.0, Par::Seq);
        for j in 0..b {
            for i in 0..m - cols {
                coef[(cols + i, j)] += cf[(i, j)];
            }
        }
    }
    if local > 0 && local < m {
        pass(basis, local, &mut w, &mut coef);
    }
    let mut passes = 0;
    loop {
        let before: Vec<f64> = (0..b).map(|j| w.as_ref().col(j).norm_l2()).collect();
        pass(basis, 0, &mut w, &mut coef);
        passes += 1;
        let ok = (0..b).all(|j| w.as_ref().col(j).norm_l2() >= 0.5 * before[j]);
        if ok || passes >= 3 {
            return passes;
        }
    }
}

/// Dense Cholesky `g = R^T R` of a small SPD matrix; `None` if not numerically SPD.
fn small_cholesky_upper(g: &Mat<f64>) -> Option<Mat<f64>> {
    let d = g.nrows();
    let mut r = Mat::<f64>::zeros(d, d);
    for j in 0..d {
        let mut s = g[(j, j)];
        for p in 0..j {
            s -= r[(p, j)] * r[(p, j)];
        }
        if !(s > 0.0 && s.is_finite()) {
            return None;
        }
        let rjj = s.sqrt();
        r[(j, j)] = rjj;
        for i in j + 1..d {
            let mut t = g[(j, i)];
            for p in 0..j {
                t -= r[(p, j)] * r[(p, i)];
            }
            r[(j, i)] = t / rjj;
        }
    }
    Some(r)
}

/// Inverse of an upper triangular matrix.
fn upper_inverse(r: &Mat<f64>) -> Mat<f64> {
    let d = r.nrows();
    let mut x = Mat::<f64>::zeros(d, d);
    for j in 0..d {
        x[(j, j)] = 1.0 / r[(j, j)];
        for i in (0..j).rev() {
            let mut s = 0.0;
            for p in i + 1..=j {
                s += r[(i, p)] * x[(p, j)];
            }
            x[(i, j)] = -s / r[(i, i)];
        }
    }
    x
}

/// One Cholesky-QR pass: `w <- w R^{-1}` with `w^T w = R^T R`; returns R.
fn cholqr_pass(w: &mut Mat<f64>) -> Option<Mat<f64>> {
    let b = w.ncols();
    let mut g = Mat::<f64>::zeros(b, b);
    matmul(
        g.as_mut(),
        Accum::Replace,
        w.transpose(),
        w.as_ref(),
        1.0,
        Par::Seq,
    );
    let r = small_cholesky_upper(&g)?;
    let rinv = upper_inverse(&r);
    let mut out = Mat::<f64>::zeros(w.nrows(), b);
    matmul(
        out.as_mut(),
        Accum::Replace,
        w.as_ref(),
        rinv.as_ref(),
        1.0,
        Par::Seq,
    );
    *w = out;
    Some(r)
}

#[inline]
fn dot(x: &[f64], y: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (xc, yc) = (x.chunks_exact(4), y.chunks_exact(4));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (a, b) in xc.zip(yc) {
        for q in 0..4 {
            acc[q] += a[q] * b[q];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (a, b) in xr.iter().zip(yr) {
        s += a * b;
    }
    s
}

/// Orthonormalise the block `w` (already orthogonal to `prev`): `w_in = w_out R`. Columns whose
/// norm fell below `1e-9` of `ref_norms` (their norm before the orthogonalisation against
/// `prev`) are replaced by random vectors orthogonal to `prev` and to the block (their column
/// of R is zero): that only happens at a Krylov breakdown. Returns R and whether the robust
/// (Gram-Schmidt) path was needed.
fn orthonormalize_block(
    w: &mut Mat<f64>,
    prev: MatRef<'_, f64>,
    ref_norms: &[f64],
    seed: u64,
    counter: &mut u64,
) -> (Mat<f64>, bool) {
    let b = w.ncols();
    let n = w.nrows();
    let norms: Vec<f64> = (0..b).map(|j| w.col(j).norm_l2()).collect();
    let healthy = (0..b).all(|j| norms[j].is_finite() && norms[j] > 1e-8 * ref_norms[j]);
    if healthy {
        // Cholesky-QR twice on the block with unit columns: R = R2 R1 diag(norms).
        let saved = w.clone();
        for (j, &nj) in norms.iter().enumerate() {
            for x in w.col_as_slice_mut(j) {
                *x /= nj;
            }
        }
        if let Some(r1) = cholqr_pass(w) {
            let d = (0..b).map(|j| r1[(j, j)]).fold(f64::INFINITY, f64::min);
            if d > 1e-5
                && let Some(r2) = cholqr_pass(w)
            {
                let mut r = Mat::<f64>::zeros(b, b);
                matmul(
                    r.as_mut(),
                    Accum::Replace,
                    r2.as_ref(),
                    r1.as_ref(),
                    1.0,
                    Par::Seq,
                );
                for (j, &nj) in norms.iter().enumerate() {
                    for i in 0..b {
                        r[(i, j)] *= nj;
                    }
                }
                return (r, false);
            }
        }
        *w = saved;
    }
    // Robust path: modified Gram-Schmidt (twice) with replacement of deficient columns.
    let mut r = Mat::<f64>::zeros(b, b);
    for j in 0..b {
        let mut x: Vec<f64> = w.col_as_slice(j).to_vec();
        for _ in 0..2 {
            for i in 0..j {
                let wi = w.col_as_slice(i);
                let d = dot(wi, &x);
                for (xp, wp) in x.iter_mut().zip(wi) {
                    *xp -= d * wp;
                }
                r[(i, j)] += d;
            }
        }
        let mut nrm = dot(&x, &x).sqrt();
        if nrm > 1e-9 * ref_norms[j] && nrm.is_finite() {
            r[(j, j)] = nrm;
        } else {
            for i in 0..b {
                r[(i, j)] = 0.0;
            }
            loop {
                let mut y =
                    Mat::from_fn(n, 1, |p, _| hash_uniform(seed ^ 0x77, p, *counter as usize));
                *counter += 1;
                let y0 = y.col(0).norm_l2();
                orth_against(prev, y.as_mut(), None);
                x = y.col_as_slice(0).to_vec();
                for _ in 0..2 {
                    for i in 0..j {
                        let wi = w.col_as_slice(i);
                        let d = dot(wi, &x);
                        for (xp, wp) in x.iter_mut().zip(wi) {
                            *xp -= d * wp;
                        }
                    }
                }
                nrm = dot(&x, &x).sqrt();
                if nrm > 1e-3 * y0 {
                    break;
                }
            }
        }
        for (wp, xp) in w.col_as_slice_mut(j).iter_mut().zip(&x) {
            *wp = xp / nrm;
        }
    }
    (r, true)
}

/// Returns `(theta descending, u = Ritz vectors (n x nw), cut_in_cluster)`.
fn block_lanczos(
    s: &LanczosSetup<'_>,
    cancel: &CancelToken,
    stats: &mut EigenStats,
) -> Result<(Vec<f64>, Mat<f64>, bool), SpectralError> {
    let n = s.sqrt_a.len();
    let c = s.z.ncols();
    let (b, m_max, nw) = (s.b, s.m_max, s.nw);
    // V = [Z | Krylov basis (m_max + b columns)]; H indexes Krylov columns only.
    let mut v = Mat::<f64>::zeros(n, c + m_max + b);
    v.subcols_mut(0, c).copy_from(s.z);
    let mut h = Mat::<f64>::zeros(m_max + b, m_max);
    let mut counter: u64 = 1 << 32;

    let mut w = Mat::from_fn(n, b, |i, j| hash_uniform(s.seed, i, j));
    let ref_norms: Vec<f64> = (0..b).map(|j| w.col(j).norm_l2()).collect();
    orth_against(s.z, w.as_mut(), None);
    let _ = orthonormalize_block(&mut w, s.z, &ref_norms, s.seed, &mut counter);
    v.subcols_mut(c, b).copy_from(&w);
    let (mut nexp, mut nv) = (0usize, b); // Krylov columns expanded / stored
    // Rayleigh-Ritz schedule (block counts): the first once the basis holds 1.5 nw vectors,
    // then predicted from the convergence rate seen so far (RR costs O(m^3)).
    let mut next_rr = (3 * nw).div_ceil(2 * b).max(1);
    let mut last_rr = (0usize, 0usize); // (block applications, converged count)

    loop {
        cancel.check()?;
        // W = A^{1/2} K^{-1} A^{1/2} X for the last block X.
        let x = v.subcols(c + nexp, b);
        let t = Instant::now();
        let mut w = Mat::from_fn(n, b, |i, j| s.sqrt_a[i] * x[(i, j)]);
        s.llt.solve_in_place(w.as_mut());
        for j in 0..b {
            for i in 0..n {
                w[(i, j)] *= s.sqrt_a[i];
            }
        }
        stats.block_applications += 1;
        stats.op_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let ref_norms: Vec<f64> = (0..b).map(|j| w.col(j).norm_l2()).collect();
        let mut coef = Mat::<f64>::zeros(c + nv, b);
        let local = (c + nexp).saturating_sub(b).max(c);
        stats.full_passes +=
            orth_local_then_full(v.subcols(0, c + nv), local, w.as_mut(), coef.as_mut());
        h.submatrix_mut(0, nexp, nv, b)
            .copy_from(coef.submatrix(c, 0, nv, b));
        let (r, robust) = orthonormalize_block(
            &mut w,
            v.subcols(0, c + nv),
            &ref_norms,
            s.seed,
            &mut counter,
        );
        stats.robust_blocks += robust as usize;
        h.submatrix_mut(nv, nexp, b, b).copy_from(&r);
        v.subcols_mut(c + nv, b).copy_from(&w);
        nexp = nv;
        nv += b;
        stats.orth_s += t.elapsed().as_secs_f64();

        let full = nexp + b > m_max;
        if !(full || (nexp >= nw + b && stats.block_applications >= next_rr)) {
            continue;
        }
        stats.rayleigh_ritz += 1;
        let t = Instant::now();
        // Rayleigh-Ritz on the symmetric part of H[0..nexp, 0..nexp].
        let hs = Mat::from_fn(nexp, nexp, |i, j| 0.5 * (h[(i, j)] + h[(j, i)]));
        let (theta_asc, sv) = symmetric_evd(&hs, "Rayleigh-Ritz eigensolver")?;
        // residual estimates ||H[nexp..nv, 0..nexp] s_i||
        let mut bs = Mat::<f64>::zeros(b, nexp);
        matmul(
            bs.as_mut(),
            Accum::Replace,
            h.submatrix(nexp, 0, b, nexp),
            sv.as_ref(),
            1.0,
            Par::Seq,
        );
        let est = |col: usize| bs.col(col).norm_l2();
        // wanted: the nw largest theta, i.e. columns nexp-1 down to nexp-nw
        let nconv = (0..nw)
            .filter(|&q| {
                let col = nexp - 1 - q;
                let th = theta_asc[col];
                th > 0.0 && est(col) <= s.tol * th
            })
            .count();
        {
            let blocks = stats.block_applications;
            let (gained, spent) = (nconv.saturating_sub(last_rr.1), blocks - last_rr.0);
            let interval = if gained > 0 {
                ((nw - nconv) * spent).div_ceil(gained) * 3 / 4
            } else {
                nw / (4 * b)
            };
            next_rr = blocks + interval.clamp(1, 8);
            last_rr = (blocks, nconv);
        }
        if nconv == nw {
            let cols: Vec<usize> = (0..nw).map(|q| nexp - 1 - q).collect();
            let theta: Vec<f64> = cols.iter().map(|&cl| theta_asc[cl]).collect();
            let sel = Mat::from_fn(nexp, nw, |i, j| sv[(i, cols[j])]);
            let mut u = Mat::<f64>::zeros(n, nw);
            matmul(
                u.as_mut(),
                Accum::Replace,
                v.subcols(c, nexp),
                sel.as_ref(),
                1.0,
                Par::Seq,
            );
            // is the next Ritz value (if well converged) in the same cluster as the last one?
            let cut = nexp > nw && {
                let (tk, tn) = (theta_asc[nexp - nw], theta_asc[nexp - nw - 1]);
                let (lk, ln) = (stats.sigma + 1.0 / tk, stats.sigma + 1.0 / tn);
                est(nexp - nw - 1) <= 1e3 * s.tol * tn
                    && (ln - lk).abs() <= s.cluster_tol * lk.abs().max(ln.abs())
            };
            stats.rr_s += t.elapsed().as_secs_f64();
            return Ok((theta, u, cut));
        }
        if !full {
            stats.rr_s += t.elapsed().as_secs_f64();
            continue;
        }
        if stats.restarts >= s.max_restarts {
            return Err(SpectralError::NoConvergence(format!(
                "{nconv} of {nw} eigenpairs converged after {} restarts (basis {m_max}, block {b})",
                stats.restarts
            )));
        }
        stats.restarts += 1;
        // Thick restart: keep the p largest Ritz vectors and the last block.
        let p = (nw + (m_max - nw) / 2).min(m_max - b);
        let cols: Vec<usize> = (0..p).map(|q| nexp - 1 - q).collect();
        let sel = Mat::from_fn(nexp, p, |i, j| sv[(i, cols[j])]);
        let mut y = Mat::<f64>::zeros(n, p);
        matmul(
            y.as_mut(),
            Accum::Replace,
            v.subcols(c, nexp),
            sel.as_ref(),
            1.0,
            Par::Seq,
        );
        let last = v.subcols(c + nexp, b).to_owned();
        let mut bnew = Mat::<f64>::zeros(b, p);
        matmul(
            bnew.as_mut(),
            Accum::Replace,
            h.submatrix(nexp, 0, b, nexp),
            sel.as_ref(),
            1.0,
            Par::Seq,
        );
        v.subcols_mut(c, p).copy_from(&y);
        v.subcols_mut(c + p, b).copy_from(&last);
        h.fill(0.0);
        for (j, &cl) in cols.iter().enumerate() {
            h[(j, j)] = theta_asc[cl];
        }
        h.submatrix_mut(p, 0, b, p).copy_from(&bnew);
        nexp = p;
        nv = p + b;
        stats.rr_s += t.elapsed().as_secs_f64();
    }
}

/// Eigen-decomposition of a symmetric matrix, ascending, `Par::Seq`; `what` names the caller in
/// the error.
fn symmetric_evd(m: &Mat<f64>, what: &str) -> Result<(Vec<f64>, Mat<f64>), SpectralError> {
    let d = m.nrows();
    let par = Par::Seq;
    let mut s = faer::diag::Diag::<f64>::zeros(d);
    let mut u = Mat::<f64>::zeros(d, d);
    let mut mem =
        faer::dyn_stack::MemBuffer::new(faer::linalg::evd::self_adjoint_evd_scratch::<f64>(
            d,
            faer::linalg::evd::ComputeEigenvectors::Yes,
            par,
            Default::default(),
        ));
    faer::linalg::evd::self_adjoint_evd(
        m.as_ref(),
        s.as_mut(),
        Some(u.as_mut()),
        par,
        faer::dyn_stack::MemStack::new(&mut mem),
        Default::default(),
    )
    .map_err(|e| SpectralError::NoConvergence(format!("{what}: {e:?}")))?;
    Ok(((0..d).map(|i| s[i]).collect(), u))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;

    fn sparse_opts() -> EigenOptions {
        EigenOptions {
            method: EigenMethod::Sparse,
            ..EigenOptions::default()
        }
    }

    fn sparse(m: &Mesh, k: usize) -> (Eigenbasis, EigenStats) {
        let (b, st) =
            compute_eigenbasis_stats(m, k, &sparse_opts(), &CancelToken::never()).unwrap();
        assert_eq!(st.method, "sparse-block-lanczos");
        (b, st)
    }

    /// The largest k' <= k such that pairs k'-1 and k' are not in the same eigenspace (so a
    /// basis of k' pairs is unique).
    fn complete_k(m: &Mesh, k: usize) -> usize {
        let (b, _) = sparse(m, k + 1);
        (2..=k)
            .rev()
            .find(|&j| b.evals[j] - b.evals[j - 1] > 1e-6 * b.evals[j])
            .unwrap()
    }

    /// Orthonormality and residuals, the latter relative to the largest eigenvalue.
    fn check_quality(b: &Eigenbasis, st: &EigenStats) {
        assert!(
            st.orthonormality_error < 1e-10,
            "{}",
            st.orthonormality_error
        );
        let lmax = b.evals.last().copied().unwrap_or(1.0).max(1e-300);
        assert!(
            b.max_residual < 1e-7 * lmax,
            "residual {} vs lambda_k {lmax}",
            b.max_residual
        );
        assert!(b.evals.windows(2).all(|w| w[0] <= w[1]), "not ascending");
    }

    #[test]
    fn sphere_spectrum_converges_to_l_l_plus_1_with_multiplicity() {
        // l = 0..4: 25 eigenvalues, groups of 2l+1 at l(l+1).
        let mut prev_err = f64::INFINITY;
        for sub in [2, 3, 4] {
            let m = generate::icosphere(sub);
            let (b, st) = sparse(&m, 25);
            check_quality(&b, &st);
            assert_eq!(b.evals[0], 0.0);
            let mut err: f64 = 0.0;
            for l in 1..5usize {
                let exact = (l * (l + 1)) as f64;
                for j in l * l..(l + 1) * (l + 1) {
                    err = err.max((b.evals[j] - exact).abs() / exact);
                }
                // the group is separated from its neighbours
                let below = b.evals[l * l - 1];
                assert!(b.evals[l * l] - below > 0.5 * (exact - (l * (l - 1)) as f64));
            }
            assert!(err < 0.15, "icosphere({sub}): relative error {err}");
            assert!(
                err < 0.5 * prev_err,
                "icosphere({sub}): {err} vs {prev_err}"
            );
            prev_err = err;
        }
        assert!(prev_err < 0.01, "finest relative error {prev_err}");
    }

    #[test]
    fn rectangle_matches_neumann_spectrum() {
        let (w, h) = (2.0, 1.0);
        let mut exact: Vec<f64> = Vec::new();
        for i in 0..10 {
            for j in 0..10 {
                let (fi, fj) = (i as f64, j as f64);
                exact.push(std::f64::consts::PI.powi(2) * (fi * fi / (w * w) + fj * fj / (h * h)));
            }
        }
        exact.sort_by(|a, b| a.total_cmp(b));
        let k = 12;
        let mut prev = f64::INFINITY;
        for (nx, ny) in [(20, 10), (40, 20)] {
            let m = generate::rectangle(w, h, nx, ny);
            let (b, st) = sparse(&m, k);
            check_quality(&b, &st);
            let err = (1..k)
                .map(|j| (b.evals[j] - exact[j]).abs() / exact[j])
                .fold(0.0, f64::max);
            assert!(err < 0.5 * prev, "{nx}x{ny}: {err} vs {prev}");
            prev = err;
        }
        assert!(prev < 0.01, "40x20 relative error {prev}");
    }

    #[test]
    fn sparse_matches_dense_reference() {
        for (m, k) in [
            (generate::icosphere(2), 30),
            (generate::capsule(0.5, 1.0, 16, 8, 5), 24),
        ] {
            let k = complete_k(&m, k);
            let (sp, st) = sparse(&m, k);
            check_quality(&sp, &st);
            let de = compute_eigenbasis_dense(&m, k).unwrap();
            for j in 0..k {
                let d = (sp.evals[j] - de.evals[j]).abs();
                assert!(
                    d < 1e-9 * de.evals[j].max(1.0),
                    "pair {j}: {} vs {}",
                    sp.evals[j],
                    de.evals[j]
                );
            }
            // same vectors, signs and rotations inside degenerate eigenspaces included
            let d = (&sp.evecs - &de.evecs).norm_max();
            assert!(d < 1e-6, "evecs differ by {d}");
        }
    }

    #[test]
    fn thick_restarts_converge_to_the_same_basis() {
        let m = generate::capsule(0.5, 1.5, 20, 12, 6);
        let k = 40;
        let (full, _) = sparse(&m, k);
        let opts = EigenOptions {
            method: EigenMethod::Sparse,
            block_size: 6,
            max_subspace: 72,
            ..EigenOptions::default()
        };
        let (r, st) = compute_eigenbasis_stats(&m, k, &opts, &CancelToken::never()).unwrap();
        assert!(st.restarts >= 2, "only {} restarts", st.restarts);
        check_quality(&r, &st);
        for j in 0..k {
            assert!((r.evals[j] - full.evals[j]).abs() < 1e-9 * full.evals[j].max(1.0));
        }
        assert!((&r.evecs - &full.evecs).norm_max() < 1e-6);
    }

    #[test]
    fn invariant_under_rigid_motion_and_scaled_by_inverse_square() {
        let m = generate::torus(1.0, 0.35, 30, 14);
        let k = 19; // ends with a complete pair (k = 20 would cut one)
        let (b0, _) = sparse(&m, k);
        let r = generate::rotation([1.0, 2.0, -0.5], 0.7);
        for (s, tr) in [
            (1.0, [3.0, -1.0, 2.0]),
            (1e3, [0.0; 3]),
            (1e-3, [1e-3, 0.0, 0.0]),
        ] {
            let mt = m.transformed(r, s, tr);
            let (b, st) = sparse(&mt, k);
            check_quality(&b, &st);
            assert!(!st.cut_in_cluster);
            assert_eq!(b.evals[0], 0.0);
            for j in 1..k {
                let expect = b0.evals[j] / (s * s);
                assert!(
                    (b.evals[j] - expect).abs() < 1e-9 * expect,
                    "s = {s}, pair {j}: {} vs {expect}",
                    b.evals[j]
                );
            }
            // the eigenvectors (x sqrt(area) to undo the scaling) are the same functions
            let d = (0..k)
                .flat_map(|j| (0..m.n_vertices()).map(move |i| (i, j)))
                .map(|(i, j)| (b.evecs[(i, j)] * s - b0.evecs[(i, j)]).abs())
                .fold(0.0, f64::max);
            assert!(d < 1e-6, "s = {s}: vectors differ by {d}");
        }
    }

    #[test]
    fn same_basis_for_permuted_faces_including_degenerate_eigenspaces() {
        // The icosphere has exactly degenerate eigenspaces (icosahedral symmetry): the basis
        // convention must pick the same vectors whatever rounding the solver sees.
        for m in [
            generate::icosphere(3),
            generate::capsule(0.4, 1.0, 18, 10, 5),
        ] {
            let k = complete_k(&m, 36);
            assert!(k >= 30);
            let (b0, st) = sparse(&m, k);
            assert!(!st.cut_in_cluster, "choose k at the end of an eigenspace");
            let (b1, _) = sparse(&m.clone(), k);
            assert_eq!(b0.evecs, b1.evecs, "not bitwise reproducible");
            let nf = m.n_faces();
            let faces: Vec<[u32; 3]> = (0..nf)
                .map(|f| {
                    let t = m.faces[(f * 7919 + 13) % nf];
                    [t[1], t[2], t[0]] // rotated corners, same orientation
                })
                .collect();
            let mut seen = vec![false; nf];
            for f in 0..nf {
                seen[(f * 7919 + 13) % nf] = true;
            }
            assert!(seen.iter().all(|&s| s), "not a permutation");
            let mp = Mesh::new(m.vertices.clone(), faces);
            let (bp, _) = sparse(&mp, k);
            for j in 0..k {
                assert!((bp.evals[j] - b0.evals[j]).abs() < 1e-10 * b0.evals[j].max(1.0));
            }
            let d = (&bp.evecs - &b0.evecs).norm_max();
            assert!(d < 1e-7, "permuted faces: evecs differ by {d}");
            // and the stated sign rule holds
            for j in 1..k {
                let s: f64 = (0..m.n_vertices())
                    .map(|i| b0.mass[i] * b0.evecs[(i, j)] * probe(i, 0))
                    .sum();
                let cl = clusters(&b0.evals, 1, 1e-8);
                let (start, _) = cl.iter().copied().find(|&(a, e)| a <= j && j < e).unwrap();
                let sj: f64 = (0..m.n_vertices())
                    .map(|i| b0.mass[i] * b0.evecs[(i, j)] * probe(i, j - start))
                    .sum();
                assert!(sj > 0.0, "pair {j}: <phi, w> = {sj} (first probe {s})");
            }
        }
    }

    #[test]
    fn two_components_give_two_zero_eigenvalues() {
        let a = generate::icosphere(2);
        let t = generate::torus(1.0, 0.3, 24, 12).transformed(
            generate::rotation([0.0, 0.0, 1.0], 0.0),
            1.0,
            [5.0, 0.0, 0.0],
        );
        let na = a.n_vertices() as u32;
        let mut v = a.vertices.clone();
        v.extend_from_slice(&t.vertices);
        let mut f = a.faces.clone();
        f.extend(t.faces.iter().map(|x| [x[0] + na, x[1] + na, x[2] + na]));
        let both = Mesh::new(v, f);
        let k = 20;
        let (b, st) = sparse(&both, k);
        check_quality(&b, &st);
        assert_eq!(st.components, 2);
        assert_eq!((b.evals[0], b.evals[1]), (0.0, 0.0));
        assert!(b.evals[2] > 0.1);
        // kernel vectors: the normalised indicators of each component
        let area_a: f64 = b.mass[..na as usize].iter().sum();
        assert!((b.evecs[(0, 0)] - 1.0 / area_a.sqrt()).abs() < 1e-12);
        assert_eq!(b.evecs[(na as usize, 0)], 0.0);
        // the spectrum is the union of the two spectra
        let (ba, _) = sparse(&a, k);
        let (bt, _) = sparse(&t, k);
        let mut union: Vec<f64> = ba.evals.iter().chain(&bt.evals).copied().collect();
        union.sort_by(|x, y| x.total_cmp(y));
        for (j, u) in union.iter().take(k).enumerate() {
            assert!((b.evals[j] - u).abs() < 1e-9 * u.max(1.0), "pair {j}");
        }
    }

    #[test]
    fn cancel_flag_stops_the_solver() {
        let m = generate::icosphere(3);
        let flag = CancelToken::new();
        flag.cancel();
        let r = compute_eigenbasis(&m, 30, &sparse_opts(), &flag);
        assert_eq!(r.unwrap_err(), SpectralError::Canceled(Canceled));
    }

    #[test]
    fn bad_requests_are_errors() {
        let m = generate::icosphere(1);
        assert!(matches!(
            compute_eigenbasis(&m, 43, &EigenOptions::default(), &CancelToken::never()),
            Err(SpectralError::TooManyEigenpairs { k: 43, n: 42 })
        ));
        let mut iso = m.clone();
        iso.vertices.push([9.0, 9.0, 9.0]); // isolated vertex: zero mass
        assert!(matches!(
            compute_eigenbasis(&iso, 5, &EigenOptions::default(), &CancelToken::never()),
            Err(SpectralError::NonPositiveMass { vertex: 42, .. })
        ));
        // small mesh: automatic choice falls back to dense, and still gives l(l+1) groups
        let (b, st) =
            compute_eigenbasis_stats(&m, 4, &EigenOptions::default(), &CancelToken::never())
                .unwrap();
        assert_eq!(st.method, "dense");
        assert!(b.evals[1..4].iter().all(|&x| (x - 2.0).abs() < 0.3));
    }
}
