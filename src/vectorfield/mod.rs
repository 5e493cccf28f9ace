//! Tangent vector-field bases on the target M and their operators D_V (paper §4-5; DESIGN.md
//! §2.6-2.7). (Issue 4.)
//!
//! A field is one tangent vector per face (`Vec<[f64; 3]>`, length n_faces), constant on the face.
//! Two bases are offered ([`crate::pipeline::FieldBasisKind`]):
//! - **Laplace-Beltrami** ([`lb_field_basis`]): `grad phi_i / sqrt(lambda_i)` and
//!   `J grad phi_i / sqrt(lambda_i)` (`J = n x`), interleaved by eigenvalue. The rotated gradients
//!   are exactly divergence-free in the P1 sense, so their `D_V` is exactly skew.
//! - **Hodge** ([`hodge::hodge_field_basis`]): eigen-1-forms of the Whitney/DEC Hodge Laplacian,
//!   solved as two scalar problems (exact part = LB gradients, co-exact part = a dual |F| problem with
//!   the Whitney mass), converted to face vectors by Whitney interpolation. See `hodge.rs`.
//!
//! Operator (DESIGN.md §2.7): `(D_V)_ij = ∫_M phi_i <V, grad phi_j> dA`, exact for per-face
//! constant V and P1 `phi`: `D_V = Phi^T B G_V` with `G_V` (n_F x k) the per-face values
//! `<V_t, grad phi_j|_t>` and `B` (n_V x n_F) spreading face values to vertices with `A_t / 3`.
//! With `Phi^T A Phi = I` this is the matrix of `f -> <V, grad f>` in the basis, i.e. the
//! reduced operator of Azencot et al. 2013; `exp(t D_V)` is the functional map of the flow for time t
//! (paper Eq. 7: `C_{phi_V^t} = exp(t D_V)`).

pub mod hodge;

use crate::cancel::{CancelToken, Canceled};
use crate::mesh::{FaceFrames, Mesh, MeshGeometry, cross, dot, scale};
use crate::spectral::Eigenbasis;
use faer::Mat;
use rayon::prelude::*;

/// A tangent vector field, one vector per face.
pub type FaceField = Vec<[f64; 3]>;

/// Per-face gradient of the P1 function `f` (length n_V).
pub fn face_gradient(mesh: &Mesh, frames: &FaceFrames, f: &[f64]) -> FaceField {
    mesh.faces
        .iter()
        .zip(&frames.hat_grads)
        .map(|(t, g)| {
            let mut v = [0.0; 3];
            for c in 0..3 {
                let w = f[t[c] as usize];
                for d in 0..3 {
                    v[d] += w * g[c][d];
                }
            }
            v
        })
        .collect()
}

/// `J V = n x V` per face (rotation by +90 degrees in each face plane).
pub fn rotate(frames: &FaceFrames, v: &[[f64; 3]]) -> FaceField {
    v.iter()
        .zip(&frames.normals)
        .map(|(x, n)| cross(*n, *x))
        .collect()
}

/// The L2 norm `sqrt(sum_t A_t |V_t|^2)` of a face field.
pub fn field_norm(frames: &FaceFrames, v: &[[f64; 3]]) -> f64 {
    v.iter()
        .zip(&frames.areas)
        .map(|(x, a)| a * dot(*x, *x))
        .sum::<f64>()
        .sqrt()
}

/// A vector-field basis on M: `fields[i]` has one vector per face; `eigenvalues[i]` is the
/// eigenvalue it comes from; `coexact[i]` tells whether it is divergence-free by construction.
#[derive(Clone, Debug)]
pub struct FieldBasis {
    pub fields: Vec<FaceField>,
    pub eigenvalues: Vec<f64>,
    pub coexact: Vec<bool>,
}

impl FieldBasis {
    pub fn len(&self) -> usize {
        self.fields.len()
    }
    pub fn is_empty(&self) -> bool {
        self.fields.is_empty()
    }
    /// `sum_i a_i V_i` (one vector per face).
    pub fn combine(&self, a: &[f64]) -> FaceField {
        let nf = self.fields.first().map_or(0, |f| f.len());
        let mut v = vec![[0.0; 3]; nf];
        for (ai, fi) in a.iter().zip(&self.fields) {
            for (x, y) in v.iter_mut().zip(fi) {
                for d in 0..3 {
                    x[d] += ai * y[d];
                }
            }
        }
        v
    }
}

/// The Laplace-Beltrami field basis `{grad phi_i / sqrt(lambda_i), J grad phi_i / sqrt(lambda_i)}`
/// for i = 1, 2, ... (the constant phi_0 and numerically null eigenvalues are skipped), interleaved
/// so that the first `n` fields come from the `ceil(n/2)` lowest eigenvalues. Each field has unit
/// L2 norm (`∫|grad phi|^2 = lambda`). Uses the face frames of `geometry` (the target M).
pub fn lb_field_basis(geometry: &MeshGeometry<'_>, basis: &Eigenbasis, n: usize) -> FieldBasis {
    let (mesh, frames) = (geometry.mesh(), geometry.face_frames());
    let mut out = FieldBasis {
        fields: Vec::with_capacity(n),
        eigenvalues: Vec::with_capacity(n),
        coexact: Vec::with_capacity(n),
    };
    let lmax = basis.evals.last().copied().unwrap_or(0.0).abs().max(1e-300);
    for i in 0..basis.k() {
        if out.fields.len() >= n {
            break;
        }
        let lam = basis.evals[i];
        if lam <= 1e-9 * lmax {
            continue;
        }
        let phi: Vec<f64> = (0..basis.n()).map(|v| basis.evecs[(v, i)]).collect();
        let g: FaceField = face_gradient(mesh, frames, &phi)
            .into_iter()
            .map(|x| scale(x, 1.0 / lam.sqrt()))
            .collect();
        let r = rotate(frames, &g);
        out.fields.push(g);
        out.eigenvalues.push(lam);
        out.coexact.push(false);
        if out.fields.len() < n {
            out.fields.push(r);
            out.eigenvalues.push(lam);
            out.coexact.push(true);
        }
    }
    out
}

/// Per-face values `<V_t, grad lambda_c>` of a field against the three hat gradients.
fn hat_speeds(frames: &FaceFrames, v: &[[f64; 3]]) -> Vec<[f64; 3]> {
    v.iter()
        .zip(&frames.hat_grads)
        .map(|(x, g)| [dot(*x, g[0]), dot(*x, g[1]), dot(*x, g[2])])
        .collect()
}

/// The reduced operator `D_V = Phi^T B G_V` (k x k) of one per-face field (DESIGN.md §2.7).
pub fn operator(mesh: &Mesh, frames: &FaceFrames, basis: &Eigenbasis, v: &[[f64; 3]]) -> Mat<f64> {
    let k = basis.k();
    let nv = basis.n();
    let phi = &basis.evecs;
    let sp = hat_speeds(frames, v);
    // W Phi (n_V x k): (W Phi)[v, j] = sum_{t ∋ v} A_t/3 * sum_c <V_t, grad lambda_c> Phi[v_c, j],
    // one column at a time (the gathers and scatters stay within one n_V-vector).
    let mut wphi = Mat::<f64>::zeros(nv, k);
    let (mut col, mut acc) = (vec![0.0; nv], vec![0.0; nv]);
    for j in 0..k {
        for (r, x) in col.iter_mut().enumerate() {
            *x = phi[(r, j)];
        }
        acc.fill(0.0);
        for (t, tri) in mesh.faces.iter().enumerate() {
            let s = sp[t];
            let [a, b, c] = tri.map(|u| u as usize);
            let g = frames.areas[t] / 3.0 * (s[0] * col[a] + s[1] * col[b] + s[2] * col[c]);
            acc[a] += g;
            acc[b] += g;
            acc[c] += g;
        }
        for (r, &x) in acc.iter().enumerate() {
            wphi[(r, j)] = x;
        }
    }
    crate::linalg::mm(phi.transpose(), wphi.as_ref())
}

/// The operators of every field of a basis (k x k each), computed in parallel over fields,
/// polling `cancel` before each field. Uses the face frames of `geometry` (the target M).
pub fn operators(
    geometry: &MeshGeometry<'_>,
    basis: &Eigenbasis,
    fields: &FieldBasis,
    cancel: &CancelToken,
) -> Result<Vec<Mat<f64>>, Canceled> {
    let (mesh, frames) = (geometry.mesh(), geometry.face_frames());
    fields
        .fields
        .par_iter()
        .map(|v| {
            cancel.check()?;
            Ok(operator(mesh, frames, basis, v))
        })
        .collect()
}

/// Relative skewness defect `||D + D^T||_F / ||D||_F`.
pub fn skew_defect(d: &Mat<f64>) -> f64 {
    let s = d + d.transpose();
    s.norm_l2() / d.norm_l2().max(1e-300)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{generate, norm, sub};
    use crate::spectral::{EigenOptions, compute_eigenbasis};

    fn ellipsoid(sub: usize) -> Mesh {
        generate::ellipsoid(sub, [1.0, 0.8, 0.6])
    }

    #[test]
    fn gradient_of_linear_function_is_exact_and_tangent() {
        let m = ellipsoid(2);
        let fr = FaceFrames::new(&m);
        let f: Vec<f64> = m
            .vertices
            .iter()
            .map(|p| 2.0 * p[0] - p[1] + 0.5 * p[2])
            .collect();
        let g = face_gradient(&m, &fr, &f);
        for (t, gt) in g.iter().enumerate() {
            let n = fr.normals[t];
            let full = [2.0, -1.0, 0.5];
            let tang = sub(full, scale(n, dot(full, n)));
            assert!(norm(sub(*gt, tang)) < 1e-12);
        }
    }

    #[test]
    fn operator_of_rotated_gradient_is_exactly_skew_and_gradient_is_not() {
        let m = ellipsoid(2);
        let b =
            compute_eigenbasis(&m, 20, &EigenOptions::default(), &CancelToken::never()).unwrap();
        let fb = lb_field_basis(&MeshGeometry::new(&m), &b, 10);
        let ops = operators(&MeshGeometry::new(&m), &b, &fb, &CancelToken::never()).unwrap();
        for (i, d) in ops.iter().enumerate() {
            let s = skew_defect(d);
            if fb.coexact[i] {
                assert!(s < 1e-12, "co-exact field {i}: skew defect {s}");
            } else {
                assert!(
                    s > 0.1,
                    "gradient field {i}: skew defect {s} unexpectedly small"
                );
            }
        }
    }

    #[test]
    fn operator_is_the_derivative_along_the_field() {
        // D_V applied to coefficients of a low-frequency function equals the projection of
        // <V, grad f>, computed independently per face and integrated against phi_i.
        let m = ellipsoid(2);
        let b =
            compute_eigenbasis(&m, 15, &EigenOptions::default(), &CancelToken::never()).unwrap();
        let fr = FaceFrames::new(&m);
        let phi2: Vec<f64> = (0..b.n()).map(|v| b.evecs[(v, 2)]).collect();
        let v = rotate(&fr, &face_gradient(&m, &fr, &phi2));
        let d = operator(&m, &fr, &b, &v);
        let j = 5;
        let phij: Vec<f64> = (0..b.n()).map(|x| b.evecs[(x, j)]).collect();
        let gj = face_gradient(&m, &fr, &phij);
        for i in 0..b.k() {
            let mut s = 0.0;
            for (t, tri) in m.faces.iter().enumerate() {
                let avg: f64 = tri.iter().map(|&x| b.evecs[(x as usize, i)]).sum::<f64>() / 3.0;
                s += fr.areas[t] * avg * dot(v[t], gj[t]);
            }
            assert!((d[(i, j)] - s).abs() < 1e-12 * (1.0 + s.abs()));
        }
        // derivation kills constants: column of phi_0 is zero
        for i in 0..b.k() {
            assert!(d[(i, 0)].abs() < 1e-12);
        }
    }

    #[test]
    fn lb_fields_have_unit_norm() {
        let m = ellipsoid(2);
        let b =
            compute_eigenbasis(&m, 12, &EigenOptions::default(), &CancelToken::never()).unwrap();
        let fb = lb_field_basis(&MeshGeometry::new(&m), &b, 8);
        let fr = FaceFrames::new(&m);
        assert_eq!(fb.len(), 8);
        for f in &fb.fields {
            assert!((field_norm(&fr, f) - 1.0).abs() < 1e-10);
        }
    }
}
