//! Point map <-> functional map (DESIGN.md §1).
//!
//! - Point map `T : N -> M` to functional map: `C_T = Phi_N^+ P_T Phi_M = Phi_N^T A_N P_T Phi_M`
//!   (k_N x k_M), `P_T` the n_N x n_M pull-back (one-hot rows for a vertex map, barycentric
//!   weights for surface points). Exact A-weighted projection (no least squares).
//! - Functional map to vertex map (Ovsjanikov et al. 2012): source vertex p goes to
//!   `argmin_q || Phi_N[p, :k_N] - C Phi_M[q, :k_M]^T ||`, i.e. nearest neighbours of the rows of
//!   `Phi_N` among the rows of `Phi_M C^T` (n_M x k_N). Exact brute force: tiles of
//!   `||b||^2 - 2 a.b` by GEMM (`Par::Seq`), rayon over source tiles. At k = 150 a k-d tree
//!   does not pay (NOTES-numerics: tiled GEMM 0.45-0.6 s vs kiddo 2.7-10 s at 12.5k x 12.5k).
//!   Ties go to the lowest target index.

use super::FmapError;
use crate::mesh::SurfacePoint;
use crate::spectral::Eigenbasis;
use faer::{Accum, Mat, MatRef, Par};
use rayon::prelude::*;

/// `C_T` (k_N x k_M) of a vertex map (`map[p]` = target vertex of source vertex p), from the
/// first `phi_source.ncols()` / `phi_target.ncols()` basis functions. `mass_source` is A_N.
pub fn vertex_map_to_fmap_kernel(
    map: &[u32],
    phi_source: MatRef<'_, f64>,
    mass_source: &[f64],
    phi_target: MatRef<'_, f64>,
) -> Result<Mat<f64>, FmapError> {
    let n = phi_source.nrows();
    check_len(map.len(), n, mass_source.len())?;
    let nm = phi_target.nrows() as u32;
    if let Some(p) = map.iter().position(|&q| q >= nm) {
        return Err(FmapError::VertexOutOfRange {
            source_vertex: p,
            target_vertex: map[p],
            n_target: nm as usize,
        });
    }
    let km = phi_target.ncols();
    let pulled = Mat::from_fn(n, km, |p, j| {
        mass_source[p] * phi_target[(map[p] as usize, j)]
    });
    Ok(project(phi_source, pulled.as_ref()))
}

/// `C_T` (k_N x k_M) of a map given as surface points on the target (`target_faces` are the
/// target mesh's faces).
pub fn surface_map_to_fmap_kernel(
    points: &[SurfacePoint],
    target_faces: &[[u32; 3]],
    phi_source: MatRef<'_, f64>,
    mass_source: &[f64],
    phi_target: MatRef<'_, f64>,
) -> Result<Mat<f64>, FmapError> {
    let n = phi_source.nrows();
    check_len(points.len(), n, mass_source.len())?;
    let nm = phi_target.nrows();
    for (p, sp) in points.iter().enumerate() {
        let Some(f) = target_faces.get(sp.face as usize) else {
            return Err(FmapError::FaceOutOfRange {
                source_vertex: p,
                face: sp.face,
                n_faces: target_faces.len(),
            });
        };
        if let Some(&v) = f.iter().find(|&&v| v as usize >= nm) {
            return Err(FmapError::VertexOutOfRange {
                source_vertex: p,
                target_vertex: v,
                n_target: nm,
            });
        }
        if sp.bary.iter().any(|b| !b.is_finite()) {
            return Err(FmapError::NonFinite(format!(
                "barycentric weights of source vertex {p}"
            )));
        }
    }
    let km = phi_target.ncols();
    let pulled = Mat::from_fn(n, km, |p, j| {
        let sp = &points[p];
        let f = target_faces[sp.face as usize];
        mass_source[p]
            * (0..3)
                .map(|c| sp.bary[c] * phi_target[(f[c] as usize, j)])
                .sum::<f64>()
    });
    Ok(project(phi_source, pulled.as_ref()))
}

fn check_len(map: usize, n: usize, mass: usize) -> Result<(), FmapError> {
    if map != n || mass != n {
        return Err(FmapError::MapLength {
            expected: n,
            found: if map != n { map } else { mass },
        });
    }
    Ok(())
}

/// `Phi_N^T W` with `Par::Seq` GEMM.
fn project(phi_source: MatRef<'_, f64>, weighted: MatRef<'_, f64>) -> Mat<f64> {
    let mut c = Mat::zeros(phi_source.ncols(), weighted.ncols());
    faer::linalg::matmul::matmul(
        c.as_mut(),
        Accum::Replace,
        phi_source.transpose(),
        weighted,
        1.0,
        Par::Seq,
    );
    c
}

/// `C_T` of a vertex map with the bases' first `k_source` x `k_target` functions.
pub fn pointmap_to_fmap(
    map: &[u32],
    source: &Eigenbasis,
    target: &Eigenbasis,
    k_source: usize,
    k_target: usize,
) -> Result<Mat<f64>, FmapError> {
    check_k(source, target, k_source, k_target)?;
    vertex_map_to_fmap_kernel(
        map,
        source.evecs.subcols(0, k_source),
        &source.mass,
        target.evecs.subcols(0, k_target),
    )
}

/// `C_T` of a surface-point map with the bases' first `k_source` x `k_target` functions.
pub fn surface_map_to_fmap(
    points: &[SurfacePoint],
    target_mesh: &crate::mesh::Mesh,
    source: &Eigenbasis,
    target: &Eigenbasis,
    k_source: usize,
    k_target: usize,
) -> Result<Mat<f64>, FmapError> {
    check_k(source, target, k_source, k_target)?;
    if target_mesh.n_vertices() != target.n() {
        return Err(FmapError::BasisMismatch {
            which: "target",
            mesh: target_mesh.n_vertices(),
            basis: target.n(),
        });
    }
    surface_map_to_fmap_kernel(
        points,
        &target_mesh.faces,
        source.evecs.subcols(0, k_source),
        &source.mass,
        target.evecs.subcols(0, k_target),
    )
}

fn check_k(
    source: &Eigenbasis,
    target: &Eigenbasis,
    k_source: usize,
    k_target: usize,
) -> Result<(), FmapError> {
    if k_source > source.k() || k_source == 0 {
        return Err(FmapError::BasisSize {
            which: "source",
            needed: k_source,
            available: source.k(),
        });
    }
    if k_target > target.k() || k_target == 0 {
        return Err(FmapError::BasisSize {
            which: "target",
            needed: k_target,
            available: target.k(),
        });
    }
    Ok(())
}

/// Index of the nearest row of `data` (n_d x d) for every row of `query` (n_q x d), exact
/// (Euclidean), ties to the lowest index. Tiled `||b||^2 - 2 a.b` through GEMM.
pub fn nearest_rows(query: MatRef<'_, f64>, data: MatRef<'_, f64>) -> Vec<u32> {
    const TQ: usize = 256;
    const TD: usize = 2048;
    let (nq, nd, d) = (query.nrows(), data.nrows(), query.ncols());
    if nd == 0 {
        return vec![0; nq];
    }
    debug_assert_eq!(data.ncols(), d);
    let dt = data.transpose().to_owned(); // d x n_d, one point per contiguous column
    let norms: Vec<f64> = (0..nd)
        .map(|j| dt.col_as_slice(j).iter().map(|x| x * x).sum())
        .collect();
    let starts: Vec<usize> = (0..nq).step_by(TQ).collect();
    let parts: Vec<Vec<u32>> = starts
        .into_par_iter()
        .map(|s| {
            let len = TQ.min(nq - s);
            let q = query.subrows(s, len).to_owned();
            let mut g = Mat::<f64>::zeros(len, TD);
            let mut best = vec![(f64::INFINITY, 0u32); len];
            let mut ds = 0;
            while ds < nd {
                let dl = TD.min(nd - ds);
                faer::linalg::matmul::matmul(
                    g.as_mut().subcols_mut(0, dl),
                    Accum::Replace,
                    q.as_ref(),
                    dt.as_ref().subcols(ds, dl),
                    -2.0,
                    Par::Seq,
                );
                for c in 0..dl {
                    let nb = norms[ds + c];
                    let col = g.col_as_slice(c);
                    for (r, b) in best.iter_mut().enumerate() {
                        let v = nb + col[r];
                        if v < b.0 {
                            *b = (v, (ds + c) as u32);
                        }
                    }
                }
                ds += dl;
            }
            best.into_iter().map(|b| b.1).collect()
        })
        .collect();
    parts.concat()
}

/// Vertex map from a functional map C (k_N x k_M) by nearest neighbours of delta functions:
/// `map[p] = argmin_q || Phi_N[p, :k_N] - C Phi_M[q, :k_M]^T ||`.
pub fn nn_vertex_map(
    c: MatRef<'_, f64>,
    source: &Eigenbasis,
    target: &Eigenbasis,
) -> Result<Vec<u32>, FmapError> {
    let (kn, km) = (c.nrows(), c.ncols());
    check_k(source, target, kn, km)?;
    if let Some((i, j)) =
        (0..kn).find_map(|i| (0..km).find(|&j| !c[(i, j)].is_finite()).map(|j| (i, j)))
    {
        return Err(FmapError::NonFinite(format!("C entry ({i}, {j})")));
    }
    Ok(nn_vertex_map_kernel(
        c,
        source.evecs.subcols(0, kn),
        target.evecs.subcols(0, km),
    ))
}

/// Kernel of [`nn_vertex_map`] on plain arrays: `phi_source` n_N x k_N, `phi_target` n_M x k_M.
pub fn nn_vertex_map_kernel(
    c: MatRef<'_, f64>,
    phi_source: MatRef<'_, f64>,
    phi_target: MatRef<'_, f64>,
) -> Vec<u32> {
    // Rows of Phi_M C^T: the images of target delta functions in source coefficients.
    let mut data = Mat::zeros(phi_target.nrows(), c.nrows());
    faer::linalg::matmul::matmul(
        data.as_mut(),
        Accum::Replace,
        phi_target,
        c.transpose(),
        1.0,
        Par::Seq,
    );
    nearest_rows(phi_source, data.as_ref())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rows_matches_brute_force_across_tiles() {
        let mut s = 99u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let q = Mat::from_fn(600, 7, |_, _| rnd());
        let d = Mat::from_fn(2500, 7, |_, _| rnd());
        let got = nearest_rows(q.as_ref(), d.as_ref());
        for i in (0..600).step_by(13) {
            let dist = |j: usize| (0..7).map(|c| (q[(i, c)] - d[(j, c)]).powi(2)).sum::<f64>();
            let best = (0..2500)
                .min_by(|&a, &b| dist(a).partial_cmp(&dist(b)).unwrap())
                .unwrap();
            assert!(dist(got[i] as usize) <= dist(best) + 1e-12, "row {i}");
        }
    }
}
