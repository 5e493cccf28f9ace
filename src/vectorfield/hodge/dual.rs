//! The dual (|F|) eigenproblem of the co-exact Hodge forms (module doc of [`super`]):
//! `S u = mu A_F u`, `S = d1 M1^{-1} d1^T`, `A_F = diag(A_t)`, the `q` smallest pairs with
//! `mu > 0`.
//!
//! Both solvers use the shift-invert operator `T = (S + sigma A_F)^{-1} A_F` (`sigma = 1 / area`),
//! applied through the sparse SPD |E| x |E| system `(M1 + d1^T (sigma A_F)^{-1} d1) y =
//! d1^T (sigma A_F)^{-1} b`, `(S + sigma A_F)^{-1} b = (sigma A_F)^{-1} (b - d1 y)`. Its
//! eigenvalues are `theta = 1 / (mu + sigma)`.
//! - [`lanczos`] (the default whenever the problem is large enough): the shift-invert block
//!   Lanczos of the Laplace-Beltrami eigensolver ([`crate::spectral::eigen`]) on the symmetric
//!   form `A_F^{1/2} (S + sigma A_F)^{-1} A_F^{1/2}`, with the kernel of `S` (the constant of
//!   every closed face component) deflated exactly, and the basis convention of the eigenbasis
//!   (probe functions on face ids, eigenvalue clusters): deterministic and independent of the
//!   solver's rotation inside a degenerate eigenspace. About 15 block applications for q = 35
//!   where the subspace iteration needs ~28 iterations of a 70-column block.
//! - [`subspace`]: the previous solver, shift-invert subspace iteration with Rayleigh-Ritz on a
//!   `max(2q, q + 10)`-column block; kept for meshes too small for the Krylov basis and as the
//!   reference the tests compare with.

use super::{HodgeError, d1, d1t, whitney_mass_triplets};
use crate::cancel::CancelToken;
use crate::linalg::{Rng, SparseLlt, UnionFind, assemble, mm};
use crate::mesh::topology::NO_FACE;
use crate::mesh::{FaceFrames, Mesh, Topology};
use crate::spectral::eigen::lanczos::{LanczosSetup, block_lanczos};
use crate::spectral::eigen::{EigenStats, canonicalize_columns};
use faer::{Mat, MatMut, MatRef, Side};
use sprs::TriMat;

/// Convergence tolerance of the Lanczos solver (relative residual of `T`, as the eigenbasis).
const LANCZOS_TOL: f64 = 1e-10;
/// Relative eigenvalue gap under which pairs form one cluster for the basis convention.
const CLUSTER_TOL: f64 = 1e-8;

/// The factorised dual problem of one mesh.
pub(super) struct Dual<'a> {
    topo: &'a Topology,
    af: &'a [f64],
    sqrt_af: Vec<f64>,
    sigma: f64,
    nf: usize,
    /// Factor of `M1 + d1^T (sigma A_F)^{-1} d1`.
    kf: SparseLlt,
    /// Factor of `M1`.
    m1f: SparseLlt,
    /// Closed face component of each face (`usize::MAX`: the face's component has a boundary),
    /// and the area of each closed component.
    closed_comp: Vec<usize>,
    closed_area: Vec<f64>,
}

impl<'a> Dual<'a> {
    pub(super) fn new(
        mesh: &Mesh,
        topo: &'a Topology,
        frames: &'a FaceFrames,
    ) -> Result<Dual<'a>, HodgeError> {
        let nf = mesh.n_faces();
        let ne = topo.n_edges();
        let area: f64 = frames.areas.iter().sum();
        let sigma = 1.0 / area;
        let m1_trip = whitney_mass_triplets(mesh, topo, frames);
        let mut k_trip = TriMat::with_capacity((ne, ne), 2 * m1_trip.nnz());
        for (&v, (i, j)) in m1_trip.triplet_iter() {
            k_trip.add_triplet(i, j, v);
        }
        for f in 0..nf {
            let w = 1.0 / (sigma * frames.areas[f]);
            for c in 0..3 {
                for c2 in 0..3 {
                    let s = (topo.face_edge_signs[f][c] * topo.face_edge_signs[f][c2]) as f64;
                    k_trip.add_triplet(
                        topo.face_edges[f][c] as usize,
                        topo.face_edges[f][c2] as usize,
                        s * w,
                    );
                }
            }
        }
        let fact = |trip: &TriMat<f64>, which: &'static str| {
            SparseLlt::new(&assemble(trip)).map_err(|e| HodgeError::Factorization {
                which,
                message: e.to_string(),
            })
        };
        let kf = fact(&k_trip, "shifted dual")?;
        let m1f = fact(&m1_trip, "Whitney mass")?;
        // Face components through interior edges; a component is closed when none of its
        // edges is a boundary edge (then its constant is in the kernel of S).
        let mut uf = UnionFind::new(nf);
        let mut open = vec![false; nf];
        for e in &topo.edge_faces {
            if e[1] == NO_FACE {
                if e[0] != NO_FACE {
                    open[e[0] as usize] = true;
                }
            } else if e[0] != NO_FACE {
                uf.union(e[0], e[1]);
            }
        }
        let roots: Vec<u32> = (0..nf as u32).map(|f| uf.find(f)).collect();
        let mut root_open = vec![false; nf];
        for f in 0..nf {
            root_open[roots[f] as usize] |= open[f];
        }
        let mut id = vec![usize::MAX; nf];
        let mut closed_area = Vec::new();
        let mut closed_comp = vec![usize::MAX; nf];
        for f in 0..nf {
            let r = roots[f] as usize;
            if root_open[r] {
                continue;
            }
            if id[r] == usize::MAX {
                id[r] = closed_area.len();
                closed_area.push(0.0);
            }
            closed_comp[f] = id[r];
            closed_area[id[r]] += frames.areas[f];
        }
        Ok(Dual {
            topo,
            af: &frames.areas,
            sqrt_af: frames.areas.iter().map(|a| a.sqrt()).collect(),
            sigma,
            nf,
            kf,
            m1f,
            closed_comp,
            closed_area,
        })
    }

    /// Dimension of the kernel of `S` (closed face components).
    pub(super) fn kernel_dim(&self) -> usize {
        self.closed_area.len()
    }

    /// `(S + sigma A_F)^{-1} b` for per-face columns b (|F| x q).
    fn shifted_solve(&self, b: MatRef<'_, f64>) -> Mat<f64> {
        let (af, sigma) = (self.af, self.sigma);
        let sb = Mat::from_fn(self.nf, b.ncols(), |f, j| b[(f, j)] / (sigma * af[f]));
        let mut y = d1t(self.topo, sb.as_ref());
        self.kf.solve_in_place(y.as_mut());
        let dy = d1(self.topo, &y);
        Mat::from_fn(self.nf, b.ncols(), |f, j| {
            (b[(f, j)] - dy[(f, j)]) / (sigma * af[f])
        })
    }

    /// `T x = (S + sigma A_F)^{-1} A_F x`, the two halves of x's columns on two threads.
    fn apply_t(&self, x: MatRef<'_, f64>) -> Mat<f64> {
        super::by_column_halves(x, |x| {
            let b = Mat::from_fn(self.nf, x.ncols(), |f, j| self.af[f] * x[(f, j)]);
            self.shifted_solve(b.as_ref())
        })
    }

    /// `u <- A_F^{1/2} (S + sigma A_F)^{-1} A_F^{1/2} u` in place (the symmetric form of T), the
    /// two halves of u's columns on two threads.
    fn apply_symmetric(&self, u: MatMut<'_, f64>) {
        let one = |mut u: MatMut<'_, f64>| {
            let sa = &self.sqrt_af;
            let b = Mat::from_fn(self.nf, u.ncols(), |f, j| sa[f] * u[(f, j)]);
            let x = self.shifted_solve(b.as_ref());
            for j in 0..u.ncols() {
                for f in 0..self.nf {
                    u[(f, j)] = sa[f] * x[(f, j)];
                }
            }
        };
        let h = u.ncols() / 2;
        if h == 0 {
            one(u);
        } else {
            let (lo, hi) = u.split_at_col_mut(h);
            rayon::join(|| one(lo), || one(hi));
        }
    }

    /// The A_F-orthonormal kernel basis in u coordinates (|F| x kernel_dim): `sqrt(A_t /
    /// area_c)` on closed component c.
    fn kernel_u(&self) -> Mat<f64> {
        Mat::from_fn(self.nf, self.kernel_dim(), |f, c| {
            if self.closed_comp[f] == c {
                (self.af[f] / self.closed_area[c]).sqrt()
            } else {
                0.0
            }
        })
    }

    /// Remove the kernel components from x's columns (A_F-orthogonal projection).
    fn deflate(&self, x: &mut Mat<f64>) {
        if self.kernel_dim() == 0 {
            return;
        }
        for j in 0..x.ncols() {
            let mut s = vec![0.0; self.kernel_dim()];
            for f in 0..self.nf {
                if let Some(c) = self.comp(f) {
                    s[c] += self.af[f] * x[(f, j)];
                }
            }
            for (c, a) in s.iter_mut().zip(&self.closed_area) {
                *c /= a;
            }
            for f in 0..self.nf {
                if let Some(c) = self.comp(f) {
                    x[(f, j)] -= s[c];
                }
            }
        }
    }

    fn comp(&self, f: usize) -> Option<usize> {
        let c = self.closed_comp[f];
        (c != usize::MAX).then_some(c)
    }

    /// The 1-forms `w_j = M1^{-1} d1^T u_j / sqrt(mu_j)` of the face functions `u` (|F| x q).
    fn forms(&self, mu: &[f64], u: MatRef<'_, f64>) -> Vec<(f64, Vec<f64>)> {
        let mut w = d1t(self.topo, u);
        self.m1f.solve_in_place(w.as_mut());
        let ne = self.topo.n_edges();
        mu.iter()
            .enumerate()
            .map(|(j, &mu)| {
                let s = 1.0 / mu.max(1e-300).sqrt();
                (mu, (0..ne).map(|e| s * w[(e, j)]).collect())
            })
            .collect()
    }
}

/// Whether the Krylov basis of [`lanczos`] fits the problem (`q` wanted pairs).
pub(super) fn lanczos_fits(dual: &Dual<'_>, q: usize) -> bool {
    let (b, m_max) = lanczos_sizes(q);
    m_max + b <= dual.nf - dual.kernel_dim()
}

/// Block size and basis size of the Lanczos solver (those of the eigenbasis for `q` pairs).
fn lanczos_sizes(q: usize) -> (usize, usize) {
    let b = if q < 40 { 8 } else { 12 };
    let m_max = (2 * q).max(q + 4 * b).div_ceil(b) * b;
    (b, m_max)
}

/// The `q` smallest non-zero pairs by block Lanczos (module doc), in the basis convention.
pub(super) fn lanczos(
    dual: &Dual<'_>,
    q: usize,
    cancel: &CancelToken,
) -> Result<Vec<(f64, Vec<f64>)>, HodgeError> {
    let (b, m_max) = lanczos_sizes(q);
    let z = dual.kernel_u();
    let apply = |u: MatMut<'_, f64>| dual.apply_symmetric(u);
    let setup = LanczosSetup {
        n: dual.nf,
        apply: &apply,
        z: z.as_ref(),
        nw: q,
        b,
        m_max,
        tol: LANCZOS_TOL,
        max_restarts: 60,
        seed: 0x9E37_79B9_7F4A_7C15,
        cluster_tol: CLUSTER_TOL,
        // sequential products, as before (the operator runs its column halves in parallel)
        par: faer::Par::Seq,
    };
    let mut stats = EigenStats {
        sigma: -dual.sigma,
        ..EigenStats::default()
    };
    let (theta, u, _) = block_lanczos(&setup, cancel, &mut stats).map_err(|e| match e {
        crate::spectral::SpectralError::Canceled(c) => HodgeError::Canceled(c),
        e => HodgeError::Lanczos(e.to_string()),
    })?;
    let mu: Vec<f64> = theta.iter().map(|t| 1.0 / t - dual.sigma).collect();
    // back to x = A_F^{-1/2} u, then the basis convention on face ids
    let mut x = Mat::from_fn(dual.nf, q, |f, j| u[(f, j)] / dual.sqrt_af[f]);
    canonicalize_columns(&mut x, &mu, dual.af, 0, CLUSTER_TOL, faer::Par::Seq);
    Ok(dual.forms(&mu, x.as_ref()))
}

/// The `q` smallest non-zero pairs by shift-invert subspace iteration (module doc).
pub(super) fn subspace(
    dual: &Dual<'_>,
    q: usize,
    cancel: &CancelToken,
) -> Result<Vec<(f64, Vec<f64>)>, HodgeError> {
    let nf = dual.nf;
    let af = dual.af;
    let mm2 = super::mm2;
    // A_F-orthonormalise columns (Cholesky QR twice).
    let orth = |x: &Mat<f64>| -> Result<Mat<f64>, HodgeError> {
        let mut x = x.clone();
        for _ in 0..2 {
            let ax = Mat::from_fn(nf, x.ncols(), |f, j| af[f] * x[(f, j)]);
            let g = mm2(x.transpose(), ax.as_ref());
            let evd = g
                .self_adjoint_eigen(Side::Lower)
                .map_err(|e| HodgeError::Dense(format!("{e:?}")))?;
            let s = evd.S().column_vector();
            let u = evd.U();
            let smax = (0..s.nrows()).map(|i| s[i]).fold(0.0f64, f64::max);
            let inv = Mat::from_fn(u.nrows(), u.ncols(), |i, j| {
                u[(i, j)] / s[j].max(1e-14 * smax).sqrt()
            });
            x = mm2(x.as_ref(), inv.as_ref());
        }
        Ok(x)
    };
    let p = (2 * q).max(q + 10).min(nf.saturating_sub(1)).max(q);
    // deterministic start: smooth-ish pseudo-random block
    let mut rng = Rng::lcg(0x9E3779B97F4A7C15);
    let mut x = Mat::from_fn(nf, p, |_, _| rng.uniform() - 0.5);
    dual.deflate(&mut x);
    x = orth(&x)?;
    let tol = 1e-9;
    let max_iter = 500;
    let mut last_res = f64::INFINITY;
    for it in 0..max_iter {
        cancel.check()?;
        let mut z = dual.apply_t(x.as_ref());
        dual.deflate(&mut z);
        // Rayleigh-Ritz on span(x): H = X^T A_F T X (T is A_F-self-adjoint)
        let az = Mat::from_fn(nf, p, |f, j| af[f] * z[(f, j)]);
        let h = mm2(x.transpose(), az.as_ref());
        let h = Mat::from_fn(p, p, |i, j| 0.5 * (h[(i, j)] + h[(j, i)]));
        let evd = h
            .self_adjoint_eigen(Side::Lower)
            .map_err(|e| HodgeError::Dense(format!("{e:?}")))?;
        // descending theta = ascending mu
        let order: Vec<usize> = (0..p).rev().collect();
        let qm = Mat::from_fn(p, p, |i, j| evd.U()[(i, order[j])]);
        let theta: Vec<f64> = order.iter().map(|&j| evd.S()[j]).collect();
        let (xr, zr) = rayon::join(
            || mm(x.as_ref(), qm.as_ref()),
            || mm(z.as_ref(), qm.as_ref()),
        );
        // residual of the q wanted pairs: ||T x - theta x||_A / theta
        let mut res = 0.0f64;
        for j in 0..q {
            let r: f64 = (0..nf)
                .map(|f| af[f] * (zr[(f, j)] - theta[j] * xr[(f, j)]).powi(2))
                .sum::<f64>()
                .sqrt();
            res = res.max(r / theta[j].abs().max(1e-300));
        }
        last_res = res;
        if res < tol {
            let mu: Vec<f64> = theta[..q].iter().map(|t| 1.0 / t - dual.sigma).collect();
            return Ok(dual.forms(&mu, xr.subcols(0, q)));
        }
        if it + 1 == max_iter {
            break;
        }
        x = orth(&zr)?;
    }
    Err(HodgeError::NoConvergence {
        iterations: max_iter,
        residual: last_res,
    })
}
