//! Hodge (Laplace-de Rham) eigen-1-forms on M (Fisher et al. 2007; NOTES-algorithms.md §2),
//! with the **Whitney (Galerkin) mass matrix** `M1` in place of the diagonal `*1`, so the mass is
//! SPD even on non-Delaunay meshes (NOTES §2.3, option 2).
//!
//! Discretisation: `d0` (|E| x |V|), `d1` (|F| x |E|) as in NOTES §2.1 with the edge orientation of
//! [`Topology`]; `*0 = A` (lumped vertex areas), `*2 = diag(1 / A_t)`. The 1-form eigenproblem is
//! `K_w w = lambda M1 w`, `K_w = M1 d0 *0^{-1} d0^T M1 + d1^T *2 d1`. Because `d0^T M1 d0 = L`
//! (the cotangent stiffness, tested), it splits into two scalar problems (NOTES §2.2):
//! - **exact** forms `d0 phi_i / sqrt(lambda_i)` for the Laplace-Beltrami pairs `L phi = lambda A phi`;
//!   their Whitney face vectors are exactly the P1 gradients `grad phi_i / sqrt(lambda_i)`;
//! - **co-exact** forms `w = M1^{-1} d1^T u / sqrt(mu)` for the dual (|F|) problem
//!   `S u = mu A_F u`, `S = d1 M1^{-1} d1^T`, `A_F = diag(A_t)` (u = `*2 psi` per face).
//!   Solved by the shift-invert block Lanczos of the eigenbasis (`dual.rs`): `(S + sigma A_F) x = b`
//!   is the sparse SPD |E| x |E| system `(M1 + d1^T (sigma A_F)^{-1} d1) y = d1^T (sigma A_F)^{-1} b`,
//!   `x = (sigma A_F)^{-1}(b - d1 y)`; the constants of closed face components (the kernel of S)
//!   are deflated, and the forms follow the eigenbasis's sign convention (probes on face ids).
//!
//! The two families are merged by eigenvalue (the whole spectrum of `K_w` is their union, tested
//! against a dense solve). Face vectors are the Whitney interpolants at the barycentre.
//!
//! **Skewness pitfall** (NOTES §2.5): the co-exact forms are divergence-free in the Whitney/DEC
//! sense, not in the P1 sense that `D_V` uses, so their operators are only approximately skew
//! (measured in the tests and in the issue note). We keep the exact operator of the traced field
//! (`D_V` of the face vectors, not a skew-symmetrised one) so that the optimised functional map is
//! the one of the flow that is actually traced.

mod dual;

use super::{FaceField, FieldBasis, face_gradient};
use crate::cancel::CancelToken;
use crate::linalg::mm;
use crate::mesh::{FaceFrames, Mesh, MeshGeometry, Topology};
use crate::spectral::Eigenbasis;
use faer::{Mat, MatRef};
use sprs::TriMat;

/// Failures of the Hodge basis.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum HodgeError {
    #[error("sparse Cholesky of the {which} matrix failed: {message}")]
    Factorization {
        which: &'static str,
        message: String,
    },
    #[error(
        "the dual eigenproblem did not converge in {iterations} iterations (residual {residual:.2e})"
    )]
    NoConvergence { iterations: usize, residual: f64 },
    #[error("the dual eigenproblem's block Lanczos failed: {0}")]
    Lanczos(String),
    #[error("dense eigen decomposition failed: {0}")]
    Dense(String),
    #[error(transparent)]
    Canceled(#[from] crate::cancel::Canceled),
}

/// Whitney mass matrix `M1` (|E| x |E|, SPD) as triplets: per face,
/// `∫ W_pq . W_rs = G_qs m_pr - G_qr m_ps - G_ps m_qr + G_pr m_qs` with `G_ab = grad l_a . grad l_b`,
/// `m_ab = A (1 + delta_ab) / 12`, signed by the edge orientation.
pub fn whitney_mass_triplets(mesh: &Mesh, topo: &Topology, frames: &FaceFrames) -> TriMat<f64> {
    let ne = topo.n_edges();
    let mut t = TriMat::with_capacity((ne, ne), 9 * mesh.n_faces());
    for f in 0..mesh.n_faces() {
        let a = frames.areas[f];
        let g = &frames.hat_grads[f];
        let gg = |x: usize, y: usize| crate::mesh::dot(g[x], g[y]);
        let m = |x: usize, y: usize| a * if x == y { 2.0 } else { 1.0 } / 12.0;
        for c in 0..3 {
            let (p, q) = ((c + 1) % 3, (c + 2) % 3);
            for c2 in 0..3 {
                let (r, s) = ((c2 + 1) % 3, (c2 + 2) % 3);
                let val = gg(q, s) * m(p, r) - gg(q, r) * m(p, s) - gg(p, s) * m(q, r)
                    + gg(p, r) * m(q, s);
                let sign = (topo.face_edge_signs[f][c] * topo.face_edge_signs[f][c2]) as f64;
                t.add_triplet(
                    topo.face_edges[f][c] as usize,
                    topo.face_edges[f][c2] as usize,
                    sign * val,
                );
            }
        }
    }
    t
}

/// `d1^T x` for per-face columns x (|F| x q) -> per-edge (|E| x q), one column at a time (each
/// entry sums its faces in face order, as before).
fn d1t(topo: &Topology, x: MatRef<'_, f64>) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(topo.n_edges(), x.ncols());
    for j in 0..x.ncols() {
        let xc = x.col(j);
        let oc = out.col_as_slice_mut(j);
        for f in 0..topo.face_edges.len() {
            let v = xc[f];
            for c in 0..3 {
                let e = topo.face_edges[f][c] as usize;
                oc[e] += topo.face_edge_signs[f][c] as f64 * v;
            }
        }
    }
    out
}

/// `d1 y` for per-edge columns y (|E| x q) -> per-face (|F| x q).
fn d1(topo: &Topology, y: &Mat<f64>) -> Mat<f64> {
    let nf = topo.face_edges.len();
    Mat::from_fn(nf, y.ncols(), |f, j| {
        (0..3)
            .map(|c| topo.face_edge_signs[f][c] as f64 * y[(topo.face_edges[f][c] as usize, j)])
            .sum()
    })
}

/// Whitney face vector (at the barycentre) of a primal 1-form `w` (one value per edge):
/// `u_t = sum_c C_c (grad l_{c+2} - grad l_{c+1}) / 3`, `C_c` the value on local edge c (CCW).
pub fn whitney_face_vectors(topo: &Topology, frames: &FaceFrames, w: &[f64]) -> FaceField {
    (0..topo.face_edges.len())
        .map(|f| {
            let g = &frames.hat_grads[f];
            let mut u = [0.0; 3];
            for c in 0..3 {
                let cc = topo.face_edge_signs[f][c] as f64 * w[topo.face_edges[f][c] as usize];
                for d in 0..3 {
                    u[d] += cc * (g[(c + 2) % 3][d] - g[(c + 1) % 3][d]) / 3.0;
                }
            }
            u
        })
        .collect()
}

/// `f(b)` for a column-wise `f`, with the two halves of b's columns on two threads (the same
/// arithmetic per column as one call).
fn by_column_halves(
    b: MatRef<'_, f64>,
    f: impl Fn(MatRef<'_, f64>) -> Mat<f64> + Sync,
) -> Mat<f64> {
    let (n, h) = (b.ncols(), b.ncols() / 2);
    if h == 0 {
        return f(b);
    }
    let (lo, hi) = rayon::join(|| f(b.subcols(0, h)), || f(b.subcols(h, n - h)));
    Mat::from_fn(lo.nrows(), n, |i, j| {
        if j < h { lo[(i, j)] } else { hi[(i, j - h)] }
    })
}

/// `a b`, see [`by_column_halves`].
fn mm2(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    by_column_halves(b, |c| mm(a, c))
}

/// Co-exact spectrum: the `q` smallest non-zero pairs of `S u = mu A_F u`, returned as
/// `(mu, w)` with `w = M1^{-1} d1^T u / sqrt(mu)` (M1-normalised 1-forms, |E| each), mu
/// ascending. Solved by shift-invert block Lanczos in the basis convention of the eigenbasis
/// (probes on face ids: the signs and the rotation inside degenerate eigenspaces are fixed), or
/// by [`coexact_eigenforms_subspace`] when the mesh is too small for the Krylov basis.
/// `cancel` is polled once per block ([`HodgeError::Canceled`]).
pub fn coexact_eigenforms(
    mesh: &Mesh,
    topo: &Topology,
    frames: &FaceFrames,
    q: usize,
    cancel: &CancelToken,
) -> Result<Vec<(f64, Vec<f64>)>, HodgeError> {
    let Some((dual, q)) = dual_problem(mesh, topo, frames, q)? else {
        return Ok(Vec::new());
    };
    if dual::lanczos_fits(&dual, q) {
        dual::lanczos(&dual, q, cancel)
    } else {
        dual::subspace(&dual, q, cancel)
    }
}

/// [`coexact_eigenforms`] by shift-invert subspace iteration with Rayleigh-Ritz (the solver
/// before the Lanczos one; signs follow its pseudo-random start block, not the basis
/// convention). For small meshes and as a reference.
pub fn coexact_eigenforms_subspace(
    mesh: &Mesh,
    topo: &Topology,
    frames: &FaceFrames,
    q: usize,
    cancel: &CancelToken,
) -> Result<Vec<(f64, Vec<f64>)>, HodgeError> {
    let Some((dual, q)) = dual_problem(mesh, topo, frames, q)? else {
        return Ok(Vec::new());
    };
    dual::subspace(&dual, q, cancel)
}

/// The dual problem and the number of co-exact forms it has room for (at most `q`); `None`
/// when that is 0.
fn dual_problem<'a>(
    mesh: &'a Mesh,
    topo: &'a Topology,
    frames: &'a FaceFrames,
    q: usize,
) -> Result<Option<(dual::Dual<'a>, usize)>, HodgeError> {
    let dual = dual::Dual::new(mesh, topo, frames)?;
    let q = q.min(mesh.n_faces().saturating_sub(dual.kernel_dim() + 1));
    Ok((q > 0).then_some((dual, q)))
}

/// The first `n` Hodge eigen-fields (exact and co-exact merged by eigenvalue), one vector per face.
/// The exact part comes from the target's Laplace-Beltrami basis (its eigenvalues label them).
/// `cancel` is polled inside the dual eigensolver. Uses the topology and face frames of
/// `geometry` (the target M).
pub fn hodge_field_basis(
    geometry: &MeshGeometry<'_>,
    basis: &Eigenbasis,
    n: usize,
    cancel: &CancelToken,
) -> Result<FieldBasis, HodgeError> {
    let (mesh, topo, frames) = (geometry.mesh(), geometry.topology(), geometry.face_frames());
    let q = n.div_ceil(2) + 10;
    let co = coexact_eigenforms(mesh, topo, frames, q, cancel)?;
    let lmax = basis.evals.last().copied().unwrap_or(0.0).abs().max(1e-300);
    let exact: Vec<usize> = (0..basis.k())
        .filter(|&i| basis.evals[i] > 1e-9 * lmax)
        .collect();
    let (mut ie, mut ic) = (0, 0);
    let mut out = FieldBasis {
        fields: Vec::with_capacity(n),
        eigenvalues: Vec::with_capacity(n),
        coexact: Vec::with_capacity(n),
    };
    while out.fields.len() < n && (ie < exact.len() || ic < co.len()) {
        let take_exact = match (exact.get(ie), co.get(ic)) {
            (Some(&i), Some((mu, _))) => basis.evals[i] <= *mu,
            (Some(_), None) => true,
            _ => false,
        };
        if take_exact {
            let i = exact[ie];
            let lam = basis.evals[i];
            let phi: Vec<f64> = (0..basis.n()).map(|v| basis.evecs[(v, i)]).collect();
            let g = face_gradient(mesh, frames, &phi)
                .into_iter()
                .map(|x| crate::mesh::scale(x, 1.0 / lam.sqrt()))
                .collect();
            out.fields.push(g);
            out.eigenvalues.push(lam);
            out.coexact.push(false);
            ie += 1;
        } else {
            let (mu, w) = &co[ic];
            out.fields.push(whitney_face_vectors(topo, frames, w));
            out.eigenvalues.push(*mu);
            out.coexact.push(true);
            ic += 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;
    use crate::spectral::{EigenOptions, compute_eigenbasis, cotangent_stiffness, lumped_mass};
    use crate::vectorfield::{operators, skew_defect};
    use faer::Side;

    fn ellipsoid(sub: usize) -> Mesh {
        generate::ellipsoid(sub, [1.0, 0.8, 0.6])
    }

    fn dense_m1(m: &Mesh, topo: &Topology, fr: &FaceFrames) -> Mat<f64> {
        let ne = topo.n_edges();
        let mut d = Mat::<f64>::zeros(ne, ne);
        for (&v, (i, j)) in whitney_mass_triplets(m, topo, fr).triplet_iter() {
            d[(i, j)] += v;
        }
        d
    }

    fn dense_d0(m: &Mesh, topo: &Topology) -> Mat<f64> {
        let mut d = Mat::<f64>::zeros(topo.n_edges(), m.n_vertices());
        for (e, [i, j]) in topo.edges.iter().enumerate() {
            d[(e, *i as usize)] = -1.0;
            d[(e, *j as usize)] = 1.0;
        }
        d
    }

    #[test]
    fn whitney_mass_reproduces_cotan_laplacian_and_d1_d0_vanishes() {
        let m = ellipsoid(1);
        let topo = Topology::new(&m);
        let fr = FaceFrames::new(&m);
        let m1 = dense_m1(&m, &topo, &fr);
        let d0 = dense_d0(&m, &topo);
        let l = crate::linalg::csc_view(&cotangent_stiffness(&m))
            .unwrap()
            .to_dense();
        let err = (d0.transpose() * &m1 * &d0 - &l).norm_l2() / l.norm_l2();
        assert!(err < 1e-13, "d0^T M1 d0 - L: {err}");
        // d1 d0 = 0
        let dd = d1(&topo, &d0);
        assert!(dd.norm_l2() < 1e-14);
        // M1 is SPD even though the ellipsoid has non-Delaunay edges
        let evd = m1.self_adjoint_eigen(Side::Lower).unwrap();
        assert!(evd.S()[0] > 0.0);
    }

    #[test]
    fn full_hodge_spectrum_is_union_of_exact_and_coexact_and_exact_forms_are_gradients() {
        let m = ellipsoid(1);
        let topo = Topology::new(&m);
        let fr = FaceFrames::new(&m);
        let (nv, ne, nf) = (m.n_vertices(), topo.n_edges(), m.n_faces());
        let m1 = dense_m1(&m, &topo, &fr);
        let d0 = dense_d0(&m, &topo);
        let a0 = lumped_mass(&m);
        let mut d1m = Mat::<f64>::zeros(nf, ne);
        for f in 0..nf {
            for c in 0..3 {
                d1m[(f, topo.face_edges[f][c] as usize)] = topo.face_edge_signs[f][c] as f64;
            }
        }
        let ainv = Mat::from_fn(nv, nv, |i, j| if i == j { 1.0 / a0[i] } else { 0.0 });
        let s2 = Mat::from_fn(nf, nf, |i, j| if i == j { 1.0 / fr.areas[i] } else { 0.0 });
        let kw = &m1 * &d0 * &ainv * d0.transpose() * &m1 + d1m.transpose() * &s2 * &d1m;
        // generalized eigenvalues via M1^{-1/2} K M1^{-1/2}
        let evd = m1.self_adjoint_eigen(Side::Lower).unwrap();
        let ih = Mat::from_fn(ne, ne, |i, j| evd.U()[(i, j)] / evd.S()[j].sqrt());
        let red = ih.transpose() * &kw * &ih;
        let full = red.self_adjoint_eigen(Side::Lower).unwrap();
        let full: Vec<f64> = (0..ne).map(|i| full.S()[i]).collect();
        let b =
            compute_eigenbasis(&m, nv, &EigenOptions::default(), &CancelToken::never()).unwrap();
        let co = coexact_eigenforms(&m, &topo, &fr, 20, &CancelToken::never()).unwrap();
        let mut union: Vec<f64> = b.evals[1..].to_vec();
        union.extend(co.iter().map(|x| x.0));
        union.sort_by(f64::total_cmp);
        for i in 0..30 {
            assert!(
                (union[i] - full[i]).abs() < 1e-8 * full[i].max(1.0),
                "eigenvalue {i}: union {} vs full {}",
                union[i],
                full[i]
            );
        }
        // exact forms d0 phi are eigenforms with the LB eigenvalue: K d0 phi = lambda M1 d0 phi
        for i in 1..6 {
            let phi = b.evecs.subcols(i, 1).to_owned();
            let w = &d0 * &phi;
            let r = &kw * &w - (&m1 * &w) * faer::Scale(b.evals[i]);
            assert!(r.norm_l2() < 1e-10 * (&kw * &w).norm_l2());
        }
        // co-exact forms are eigenforms too, and M1-normalised
        for (mu, w) in co.iter().take(5) {
            let wv = Mat::from_fn(ne, 1, |e, _| w[e]);
            let r = &kw * &wv - (&m1 * &wv) * faer::Scale(*mu);
            assert!(r.norm_l2() < 1e-7 * (&kw * &wv).norm_l2());
            let nrm = (wv.transpose() * &m1 * &wv)[(0, 0)];
            assert!((nrm - 1.0).abs() < 1e-8);
        }
    }

    #[test]
    fn lanczos_and_subspace_iteration_agree_and_the_lanczos_signs_follow_the_probes() {
        let m = ellipsoid(3);
        let topo = Topology::new(&m);
        let fr = FaceFrames::new(&m);
        let never = CancelToken::never();
        let a = coexact_eigenforms(&m, &topo, &fr, 24, &never).unwrap();
        let b = coexact_eigenforms_subspace(&m, &topo, &fr, 24, &never).unwrap();
        assert_eq!(a.len(), 24);
        assert_eq!(b.len(), 24);
        let m1 = dense_m1(&m, &topo, &fr);
        for (j, ((mu_a, wa), (mu_b, wb))) in a.iter().zip(&b).enumerate() {
            assert!(
                (mu_a - mu_b).abs() < 1e-8 * mu_a,
                "pair {j}: {mu_a} vs {mu_b}"
            );
            // same form up to sign: |<wa, wb>_M1| = 1 (the ellipsoid's spectrum is simple)
            let (va, vb) = (
                Mat::from_fn(wa.len(), 1, |e, _| wa[e]),
                Mat::from_fn(wb.len(), 1, |e, _| wb[e]),
            );
            let c = (va.transpose() * &m1 * &vb)[(0, 0)];
            assert!((c.abs() - 1.0).abs() < 1e-6, "pair {j}: <wa, wb> = {c}");
        }
        // The Lanczos forms are in the basis convention: u_j = *2 d1 w_j... checked through
        // <u_j, probe_0>_{A_F} > 0 with u = mu^{1/2} (d1 w) / A_F (d1 M1^{-1} d1^T u = mu A_F u).
        for (mu, w) in &a {
            let wv = Mat::from_fn(w.len(), 1, |e, _| w[e]);
            let dw = d1(&topo, &wv);
            let s: f64 = (0..m.n_faces())
                .map(|f| dw[(f, 0)] * crate::spectral::eigen::probe(f, 0))
                .sum();
            assert!(s * mu.sqrt() > 0.0);
        }
    }

    #[test]
    fn unit_sphere_spectrum_is_l_l_plus_one_with_multiplicity_2_2l_plus_1() {
        let m = generate::icosphere(3);
        let b =
            compute_eigenbasis(&m, 20, &EigenOptions::default(), &CancelToken::never()).unwrap();
        let fb = hodge_field_basis(&MeshGeometry::new(&m), &b, 16, &CancelToken::never()).unwrap();
        for i in 0..6 {
            assert!(
                (fb.eigenvalues[i] - 2.0).abs() < 0.05,
                "{:?}",
                fb.eigenvalues
            );
        }
        for i in 6..16 {
            assert!(
                (fb.eigenvalues[i] - 6.0).abs() < 0.2,
                "{:?}",
                fb.eigenvalues
            );
        }
        assert_eq!(fb.coexact.iter().filter(|&&c| c).count(), 8);
    }

    #[test]
    fn coexact_operators_are_only_approximately_skew() {
        // NOTES §2.5: divergence-free in the DEC sense, not in the P1 sense used by D_V.
        let m = ellipsoid(2);
        let b =
            compute_eigenbasis(&m, 30, &EigenOptions::default(), &CancelToken::never()).unwrap();
        let fb = hodge_field_basis(&MeshGeometry::new(&m), &b, 12, &CancelToken::never()).unwrap();
        let ops = operators(&MeshGeometry::new(&m), &b, &fb, &CancelToken::never()).unwrap();
        let mut worst: f64 = 0.0;
        for (i, d) in ops.iter().enumerate() {
            let s = skew_defect(d);
            if fb.coexact[i] {
                assert!(s < 0.5, "co-exact field {i}: skew defect {s}");
                worst = worst.max(s);
            } else {
                assert!(s > 0.1);
            }
        }
        assert!(
            worst > 1e-6,
            "co-exact Whitney fields unexpectedly exactly skew"
        );
    }
}
