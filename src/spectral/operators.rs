//! Cotangent stiffness and lumped mass matrices (PSD convention, see [`crate::spectral`]).

use crate::linalg::assemble;
use crate::mesh::{Mesh, cross, dot, norm, sub};
use sprs::{CsMat, TriMat};

/// Cotangent of the angle at `o` in the triangle (o, a, b).
#[inline]
pub fn cot_at(o: [f64; 3], a: [f64; 3], b: [f64; 3]) -> f64 {
    let u = sub(a, o);
    let v = sub(b, o);
    let c = norm(cross(u, v));
    if c == 0.0 { 0.0 } else { dot(u, v) / c }
}

/// Triplets of the cotangent stiffness `L` (n x n, symmetric PSD, `L 1 = 0`); duplicates are to
/// be summed.
pub fn cotangent_stiffness_triplets(mesh: &Mesh) -> TriMat<f64> {
    let n = mesh.n_vertices();
    let mut t = TriMat::with_capacity((n, n), 12 * mesh.n_faces());
    for f in 0..mesh.n_faces() {
        let idx = mesh.faces[f];
        let p = mesh.face_points(f);
        for c in 0..3 {
            let (i, j) = ((c + 1) % 3, (c + 2) % 3);
            let w = 0.5 * cot_at(p[c], p[i], p[j]);
            let (vi, vj) = (idx[i] as usize, idx[j] as usize);
            t.add_triplet(vi, vj, -w);
            t.add_triplet(vj, vi, -w);
            t.add_triplet(vi, vi, w);
            t.add_triplet(vj, vj, w);
        }
    }
    t
}

/// Cotangent stiffness `L` (n x n, CSC, symmetric PSD, `L 1 = 0`, Neumann on boundaries; every
/// diagonal entry stored).
pub fn cotangent_stiffness(mesh: &Mesh) -> CsMat<f64> {
    assemble(&cotangent_stiffness_triplets(mesh))
}

/// Lumped barycentric mass: one third of the incident face areas per vertex (length n,
/// `sum = area`).
pub fn lumped_mass(mesh: &Mesh) -> Vec<f64> {
    let mut a = vec![0.0; mesh.n_vertices()];
    for (f, area) in mesh.face_areas().into_iter().enumerate() {
        for &v in &mesh.faces[f] {
            a[v as usize] += area / 3.0;
        }
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;

    #[test]
    fn stiffness_kills_constants_and_is_symmetric() {
        for m in [generate::icosphere(2), generate::rectangle(2.0, 1.0, 6, 4)] {
            let l = cotangent_stiffness(&m);
            let n = m.n_vertices();
            let d = crate::linalg::csc_view(&l).unwrap().to_dense();
            for i in 0..n {
                let s: f64 = (0..n).map(|j| d[(i, j)]).sum();
                assert!(s.abs() < 1e-12, "row {i} sums to {s}");
                for j in 0..n {
                    assert!((d[(i, j)] - d[(j, i)]).abs() < 1e-14);
                }
            }
        }
    }

    #[test]
    fn mass_sums_to_area() {
        let m = generate::torus(2.0, 0.5, 20, 10);
        let a: f64 = lumped_mass(&m).iter().sum();
        assert!((a - m.area()).abs() < 1e-12 * m.area());
    }
}
