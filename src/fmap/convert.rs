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

/// Query rows per parallel task and data rows per GEMM tile of [`nearest_rows`].
const TQ: usize = 256;
const TD: usize = 1024;

/// Scalar of a [`scan`]: `f64` (exact) or `f32` (screening).
trait ScanScalar: faer::traits::RealField + Copy + PartialOrd + Send + Sync {
    const INFINITY: Self;
    fn of(x: f64) -> Self;
}

impl ScanScalar for f64 {
    const INFINITY: f64 = f64::INFINITY;
    fn of(x: f64) -> f64 {
        x
    }
}

impl ScanScalar for f32 {
    const INFINITY: f32 = f32::INFINITY;
    fn of(x: f64) -> f32 {
        x as f32
    }
}

/// What a [`scan`] keeps per query row of a tile while it runs over the data rows.
trait Keep<T>: Send {
    fn new(len: usize) -> Self;
    /// Data row `idx` (squared norm `nb`) against the tile's rows: `col[r] = -2 a_r . b`.
    fn update(&mut self, col: &[T], nb: T, idx: u32);
}

/// The least value `||b||^2 - 2 a.b` and its index (ties: the lowest index).
struct Best<T> {
    v: Vec<T>,
    i: Vec<u32>,
}

impl<T: ScanScalar> Keep<T> for Best<T> {
    fn new(len: usize) -> Self {
        Best {
            v: vec![T::INFINITY; len],
            i: vec![0; len],
        }
    }
    fn update(&mut self, col: &[T], nb: T, idx: u32) {
        // equal-length slices and selects without branches: the loop vectorises
        let n = col.len();
        let (bv, bi) = (&mut self.v[..n], &mut self.i[..n]);
        for r in 0..n {
            let v = nb + col[r];
            let (o, oi) = (bv[r], bi[r]);
            let lt = v < o;
            bv[r] = if lt { v } else { o };
            bi[r] = if lt { idx } else { oi };
        }
    }
}

/// [`Best`] and the second-least value (the screening gap).
struct BestTwo<T> {
    best: Best<T>,
    second: Vec<T>,
}

impl<T: ScanScalar> Keep<T> for BestTwo<T> {
    fn new(len: usize) -> Self {
        BestTwo {
            best: Best::new(len),
            second: vec![T::INFINITY; len],
        }
    }
    fn update(&mut self, col: &[T], nb: T, idx: u32) {
        let Best { v: b1, i: i1 } = &mut self.best;
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked just above).
            unsafe { best_two_avx512(col, nb, idx, b1, &mut self.second, i1) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            unsafe { best_two_avx2(col, nb, idx, b1, &mut self.second, i1) };
            return;
        }
        best_two(col, nb, idx, b1, &mut self.second, i1);
    }
}

/// [`BestTwo::update`]'s loop: both candidates computed, then selected, over equal-length
/// slices (the loop vectorises).
#[inline(always)]
fn best_two<T: ScanScalar>(col: &[T], nb: T, idx: u32, b1: &mut [T], b2: &mut [T], i1: &mut [u32]) {
    let n = col.len();
    let (b1, i1, b2) = (&mut b1[..n], &mut i1[..n], &mut b2[..n]);
    for r in 0..n {
        let v = nb + col[r];
        let (o1, o2, oi) = (b1[r], b2[r], i1[r]);
        let lt1 = v < o1;
        let lt2 = v < o2;
        let s = if lt2 { v } else { o2 };
        b2[r] = if lt1 { o1 } else { s };
        b1[r] = if lt1 { v } else { o1 };
        i1[r] = if lt1 { idx } else { oi };
    }
}

/// `$name`: [`best_two`] compiled with the target feature `$feature` (the binary's baseline is
/// SSE2: AVX2 gives 8 lanes of f32, AVX-512 16).
macro_rules! best_two_with_feature {
    ($name:ident, $feature:literal) => {
        /// # Safety
        /// The CPU must support the target feature this is compiled for.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feature)]
        unsafe fn $name<T: ScanScalar>(
            col: &[T],
            nb: T,
            idx: u32,
            b1: &mut [T],
            b2: &mut [T],
            i1: &mut [u32],
        ) {
            best_two(col, nb, idx, b1, b2, i1)
        }
    };
}
best_two_with_feature!(best_two_avx512, "avx512f");
best_two_with_feature!(best_two_avx2, "avx2");

/// The one tiled scan of [`nearest_rows`] and [`nearest_rows_f64`]: for every tile of `TQ`
/// query rows (rayon), the GEMM `-2 Q dt` over tiles of `TD` data columns (`Par::Seq`), each
/// column added to its squared norm (`norms`, scalar `T`) and handed to a [`Keep`]; `finish`
/// turns a tile's `(first row, Keep)` into its rows' results. `dt` is d x n_d (the data
/// transposed, one row per contiguous column), in scalar `T`.
fn scan<T: ScanScalar, K: Keep<T>, R: Send>(
    query: MatRef<'_, f64>,
    dt: MatRef<'_, T>,
    norms: &[T],
    finish: impl Fn(usize, K) -> Vec<R> + Sync,
) -> Vec<R> {
    let (nq, nd, d) = (query.nrows(), dt.ncols(), query.ncols());
    let starts: Vec<usize> = (0..nq).step_by(TQ).collect();
    let parts: Vec<Vec<R>> = starts
        .into_par_iter()
        .map(|s| {
            let len = TQ.min(nq - s);
            let q = Mat::<T>::from_fn(len, d, |r, c| T::of(query[(s + r, c)]));
            let mut g = Mat::<T>::zeros(len, TD);
            let mut keep = K::new(len);
            let mut ds = 0;
            while ds < nd {
                let dl = TD.min(nd - ds);
                faer::linalg::matmul::matmul(
                    g.as_mut().subcols_mut(0, dl),
                    Accum::Replace,
                    q.as_ref(),
                    dt.subcols(ds, dl),
                    T::of(-2.0),
                    Par::Seq,
                );
                for c in 0..dl {
                    keep.update(&g.col_as_slice(c)[..len], norms[ds + c], (ds + c) as u32);
                }
                ds += dl;
            }
            finish(s, keep)
        })
        .collect();
    parts.into_iter().flatten().collect()
}

/// `data` (n_d x d) transposed to d x n_d in scalar `T`, and the squared norms of its rows
/// (summed in f64, in column order).
fn transposed<T: ScanScalar>(data: MatRef<'_, f64>) -> (Mat<T>, Vec<f64>) {
    let (nd, d) = (data.nrows(), data.ncols());
    let dt = Mat::<T>::from_fn(d, nd, |i, j| T::of(data[(j, i)]));
    let norms = (0..nd)
        .map(|j| (0..d).map(|i| data[(j, i)] * data[(j, i)]).sum())
        .collect();
    (dt, norms)
}

/// Index of the nearest row of `data` (n_d x d) for every row of `query` (n_q x d), exact
/// (Euclidean), ties to the lowest index.
///
/// Screening in f32, certified in f64: tiles of `||b||^2 - 2 a.b` by f32 GEMM (`Par::Seq`, rayon
/// over query tiles) keep the best and second-best value per query row. With `u = 2^-24` the
/// f32 value of every data row is within `tol = (2d + 16) u (|a| B + B^2)` of the exact one
/// (`B` the largest data-row norm; the dot-product bound holds for any summation order), so
/// when `second - best > 2.5 tol` the f32 winner is the exact nearest row. The other rows (near
/// ties, non-finite values) are recomputed by [`nearest_rows_f64`]. The result is the one of
/// [`nearest_rows_f64`].
pub fn nearest_rows(query: MatRef<'_, f64>, data: MatRef<'_, f64>) -> Vec<u32> {
    let (nq, nd, d) = (query.nrows(), data.nrows(), query.ncols());
    if nd == 0 {
        return vec![0; nq];
    }
    debug_assert_eq!(data.ncols(), d);
    let (dt, norms64) = transposed::<f32>(data);
    let norms: Vec<f32> = norms64.iter().map(|&x| x as f32).collect();
    let b_max = norms64.iter().fold(0.0f64, |m, &x| m.max(x)).sqrt();
    let u = f64::from(f32::EPSILON) * 0.5;
    let certify = |s: usize, k: BestTwo<f32>| -> Vec<Option<u32>> {
        let (b1, i1, b2) = (&k.best.v, &k.best.i, &k.second);
        (0..b1.len())
            .map(|r| {
                let a = (0..d)
                    .map(|c| query[(s + r, c)] * query[(s + r, c)])
                    .sum::<f64>()
                    .sqrt();
                let tol = (2 * d + 16) as f64 * u * (a * b_max + b_max * b_max);
                let gap = f64::from(b2[r]) - f64::from(b1[r]);
                (b1[r].is_finite() && gap > 2.5 * tol).then_some(i1[r])
            })
            .collect()
    };
    let mut out = scan(query, dt.as_ref(), &norms, certify);
    let redo: Vec<usize> = (0..nq).filter(|&p| out[p].is_none()).collect();
    if !redo.is_empty() {
        let sub = Mat::from_fn(redo.len(), d, |r, c| query[(redo[r], c)]);
        let fixed = nearest_rows_f64(sub.as_ref(), data);
        for (&p, f) in redo.iter().zip(fixed) {
            out[p] = Some(f);
        }
    }
    out.into_iter().map(|x| x.unwrap_or(0)).collect()
}

/// [`nearest_rows`] entirely in f64 (the reference; also used for the rows that f32 screening
/// cannot certify): the same [`scan`] in f64, keeping only the best value.
pub fn nearest_rows_f64(query: MatRef<'_, f64>, data: MatRef<'_, f64>) -> Vec<u32> {
    let (nq, nd) = (query.nrows(), data.nrows());
    if nd == 0 {
        return vec![0; nq];
    }
    debug_assert_eq!(data.ncols(), query.ncols());
    let (dt, norms) = transposed::<f64>(data);
    scan(query, dt.as_ref(), &norms, |_, k: Best<f64>| k.i)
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

    /// Rows of `Phi_M C^T` and `Phi_N` on a generated pair (an ellipsoid and its bent copy),
    /// `C` the ground truth perturbed (sign flips, mixing), at k = 30.
    fn spectral_pair(sub: usize, k: usize) -> (Mat<f64>, Mat<f64>) {
        use crate::cancel::CancelToken;
        use crate::mesh::generate;
        use crate::spectral::{EigenOptions, compute_eigenbasis};
        let m = generate::ellipsoid(sub, [1.2, 0.8, 0.6]);
        let n = generate::bend_along_x(&m, 1.5);
        let o = EigenOptions::default();
        let bn = compute_eigenbasis(&n, k, &o, &CancelToken::never()).unwrap();
        let bm = compute_eigenbasis(&m, k, &o, &CancelToken::never()).unwrap();
        let id: Vec<u32> = (0..n.n_vertices() as u32).collect();
        let mut c = pointmap_to_fmap(&id, &bn, &bm, k, k).unwrap();
        let mut rng = crate::linalg::Rng::lcg(3);
        for i in 0..k {
            for j in 0..k {
                c[(i, j)] += 0.05 * (rng.uniform() - 0.5);
            }
        }
        let mut data = Mat::zeros(bm.n(), k);
        faer::linalg::matmul::matmul(
            data.as_mut(),
            Accum::Replace,
            bm.evecs.as_ref(),
            c.transpose(),
            1.0,
            Par::Seq,
        );
        (bn.evecs.clone(), data)
    }

    /// The best/second-best update as it runs (AVX-512, AVX2 or portable, whichever the CPU
    /// has) against a plain scalar reference with branches, on columns with ties (values on a
    /// coarse grid), infinities and NaN: same best values, indices and second values.
    #[test]
    fn best_two_update_matches_a_scalar_reference_on_every_path() {
        let mut rng = crate::linalg::Rng::lcg(5);
        let len = 203; // not a multiple of any vector width
        let mut keep = BestTwo::<f32>::new(len);
        let mut portable = BestTwo::<f32>::new(len);
        let mut avx2 = BestTwo::<f32>::new(len);
        #[cfg(target_arch = "x86_64")]
        let has_avx2 = std::arch::is_x86_feature_detected!("avx2");
        let (mut r1, mut r2, mut ri) = (
            vec![f32::INFINITY; len],
            vec![f32::INFINITY; len],
            vec![0u32; len],
        );
        for idx in 0..300u32 {
            let col: Vec<f32> = (0..len)
                .map(|r| match (idx as usize + r) % 97 {
                    0 => f32::INFINITY,
                    1 => f32::NAN,
                    _ => (rng.uniform() * 16.0).floor() as f32 - 8.0,
                })
                .collect();
            let nb = (idx % 7) as f32;
            keep.update(&col, nb, idx);
            let Best { v, i } = &mut portable.best;
            best_two(&col, nb, idx, v, &mut portable.second, i);
            #[cfg(target_arch = "x86_64")]
            if has_avx2 {
                let Best { v, i } = &mut avx2.best;
                // SAFETY: the CPU has AVX2 (checked above).
                unsafe { best_two_avx2(&col, nb, idx, v, &mut avx2.second, i) };
            }
            for r in 0..len {
                let x = nb + col[r];
                if x < r1[r] {
                    r2[r] = r1[r];
                    r1[r] = x;
                    ri[r] = idx;
                } else if x < r2[r] {
                    r2[r] = x;
                }
            }
        }
        let mut paths = vec![(&keep, "dispatched"), (&portable, "portable")];
        #[cfg(target_arch = "x86_64")]
        if has_avx2 {
            paths.push((&avx2, "avx2"));
        }
        for (k, name) in paths {
            assert_eq!(k.best.i, ri, "{name}: indices");
            assert_eq!(k.best.v, r1, "{name}: best values");
            assert_eq!(k.second, r2, "{name}: second values");
        }
    }

    /// Exact brute force: `argmin_j sum_c (a_c - b_c)^2`, ties to the lowest index.
    fn brute_force(q: MatRef<'_, f64>, d: MatRef<'_, f64>, i: usize) -> (usize, f64) {
        let dist = |j: usize| {
            (0..q.ncols())
                .map(|c| (q[(i, c)] - d[(j, c)]).powi(2))
                .sum::<f64>()
        };
        (0..d.nrows()).fold((0, f64::INFINITY), |(bj, bd), j| {
            let dj = dist(j);
            if dj < bd { (j, dj) } else { (bj, bd) }
        })
    }

    #[test]
    fn screened_search_equals_exact_brute_force_on_a_generated_pair() {
        let (q, d) = spectral_pair(3, 30);
        let fast = nearest_rows(q.as_ref(), d.as_ref());
        assert_eq!(fast, nearest_rows_f64(q.as_ref(), d.as_ref()));
        let mut near_ties = 0;
        for (i, &f) in fast.iter().enumerate() {
            let (j, dj) = brute_force(q.as_ref(), d.as_ref(), i);
            if f as usize != j {
                // only a tie at rounding level may differ (GEMM form vs direct differences)
                let (_, df) = brute_force(q.as_ref(), d.subrows(f as usize, 1), i);
                assert!(df - dj <= 1e-12 * dj.max(1e-300), "row {i}: {f} vs {j}");
                near_ties += 1;
            }
        }
        assert!(near_ties <= fast.len() / 1000, "{near_ties} near ties");
    }

    #[test]
    fn f32_screening_returns_the_f64_result_including_ties() {
        let mut rng = crate::linalg::Rng::lcg(7);
        let mut rnd = || rng.uniform() - 0.5;
        let (nq, nd, d) = (700, 2300, 40);
        let q = Mat::from_fn(nq, d, |_, _| rnd());
        let mut data = Mat::from_fn(nd, d, |_, _| rnd());
        // Exact duplicates of data rows (ties: the lowest index must win), and queries a hair
        // (far below f32 resolution) closer to one of two duplicates.
        for j in 0..d {
            data[(2000, j)] = data[(5, j)];
            data[(2001, j)] = data[(1500, j)];
        }
        let mut q = q;
        for j in 0..d {
            q[(0, j)] = data[(5, j)];
            q[(1, j)] = data[(1500, j)] + if j == 0 { 1e-12 } else { 0.0 };
            q[(2, j)] = 0.5 * (data[(10, j)] + data[(11, j)]);
        }
        let fast = nearest_rows(q.as_ref(), data.as_ref());
        let exact = nearest_rows_f64(q.as_ref(), data.as_ref());
        assert_eq!(fast, exact);
        assert_eq!(fast[0], 5);
        assert_eq!(fast[1], 1500);
    }

    #[test]
    fn nearest_rows_matches_brute_force_across_tiles() {
        let mut rng = crate::linalg::Rng::lcg(99);
        let mut rnd = || rng.uniform();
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
