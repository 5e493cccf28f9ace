//! ZoomOut (Melzi, Ren, Rodolà, Sharma, Wonka, Ovsjanikov, SIGGRAPH Asia 2019), in the
//! convention of DESIGN.md §1 (C is k_N x k_M, T : N -> M; NOTES-algorithms §3).
//!
//! Starting from the leading `k0 x k0` block of C (Appendix B order):
//! ```text
//! (kn, km) = (k0, k0)
//! loop:
//!     T = NN(C)                               # source vertex p -> argmin_q |Phi_N[p] - C Phi_M[q]|
//!     if (kn, km) = (kn_final, km_final): stop
//!     kn, km += step (capped at the finals)
//!     C = Phi_N[:, :kn]^T A_N P_T Phi_M[:, :km]  # exact A-weighted projection, full meshes
//! ```
//! Returns the final C (kn_final x km_final) and the vertex map from it.
//!
//! [`zoomout_sampled`] runs the loop on vertex samples (Magnet & Ovsjanikov, "Scalable and
//! Efficient Functional Map Computations on Dense Meshes", EG 2023): the NN step maps each source
//! sample to the nearest target *sample*, and C is the A-weighted least-squares fit on the sample
//! pairs, `C = argmin |Phi_N[S] C - Phi_M[T(S)]|^2_{A_S}` (`Phi_N[S]^T A_S Phi_N[S]` is only close
//! to I on samples, so the normal equations are solved). Before the last fit the source samples
//! are matched to every target vertex, and the last map is the full NN of the final C. Cost per iteration O(s_N s_M k) instead of O(n_N n_M k).

use super::FmapError;
use super::convert::{nearest_rows, nn_vertex_map_kernel, vertex_map_to_fmap_kernel};
use crate::spectral::Eigenbasis;
use faer::linalg::solvers::Solve;
use faer::{Accum, Mat, MatRef, Par};

/// Options of [`zoomout`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ZoomOutOptions {
    /// Initial size: the leading `k0 x k0` block of the input C is used (capped at C's size).
    pub k0: usize,
    /// Final sizes `(k_N, k_M)`; `None` = each basis' full k.
    pub k_final: Option<(usize, usize)>,
    /// Growth per iteration (>= 1).
    pub step: usize,
}

impl Default for ZoomOutOptions {
    fn default() -> Self {
        ZoomOutOptions {
            k0: 30,
            k_final: None,
            step: 5,
        }
    }
}

/// Result of [`zoomout`].
#[derive(Clone, Debug)]
pub struct ZoomOutResult {
    /// Final functional map (k_N x k_M).
    pub c: Mat<f64>,
    /// Vertex map source -> target from the final C.
    pub map: Vec<u32>,
    /// Number of NN conversions done.
    pub iterations: usize,
}

/// ZoomOut refinement of `c0` (any size >= 1 x 1) between the two bases.
pub fn zoomout(
    c0: MatRef<'_, f64>,
    source: &Eigenbasis,
    target: &Eigenbasis,
    opts: &ZoomOutOptions,
) -> Result<ZoomOutResult, FmapError> {
    if opts.step == 0 {
        return Err(FmapError::InvalidOption("ZoomOut step must be >= 1".into()));
    }
    let (fn_, fm) = opts.k_final.unwrap_or((source.k(), target.k()));
    if fn_ > source.k() || fn_ == 0 {
        return Err(FmapError::BasisSize {
            which: "source",
            needed: fn_,
            available: source.k(),
        });
    }
    if fm > target.k() || fm == 0 {
        return Err(FmapError::BasisSize {
            which: "target",
            needed: fm,
            available: target.k(),
        });
    }
    let mut kn = opts.k0.max(1).min(c0.nrows()).min(fn_);
    let mut km = opts.k0.max(1).min(c0.ncols()).min(fm);
    if kn == 0 || km == 0 {
        return Err(FmapError::Shape("empty initial functional map".into()));
    }
    if let Some((i, j)) =
        (0..kn).find_map(|i| (0..km).find(|&j| !c0[(i, j)].is_finite()).map(|j| (i, j)))
    {
        return Err(FmapError::NonFinite(format!("C entry ({i}, {j})")));
    }
    let mut c = c0.submatrix(0, 0, kn, km).to_owned();
    let mut iterations = 0;
    loop {
        let map = nn_vertex_map_kernel(
            c.as_ref(),
            source.evecs.subcols(0, kn),
            target.evecs.subcols(0, km),
        );
        iterations += 1;
        if kn == fn_ && km == fm {
            return Ok(ZoomOutResult { c, map, iterations });
        }
        kn = (kn + opts.step).min(fn_);
        km = (km + opts.step).min(fm);
        c = vertex_map_to_fmap_kernel(
            &map,
            source.evecs.subcols(0, kn),
            &source.mass,
            target.evecs.subcols(0, km),
        )?;
    }
}

/// Vertex samples of both meshes for [`zoomout_sampled`] (ids into each basis' vertices).
#[derive(Clone, Debug, PartialEq)]
pub struct ZoomOutSamples {
    pub source: Vec<u32>,
    pub target: Vec<u32>,
}

impl ZoomOutSamples {
    /// `count` farthest-point samples on each mesh ([`crate::mesh::Mesh::farthest_point_samples`]).
    pub fn farthest(
        source: &crate::mesh::Mesh,
        target: &crate::mesh::Mesh,
        count: usize,
    ) -> ZoomOutSamples {
        let (s, t) = rayon::join(
            || source.farthest_point_samples(count),
            || target.farthest_point_samples(count),
        );
        ZoomOutSamples {
            source: s,
            target: t,
        }
    }
}

/// ZoomOut of `c0` on vertex samples (module doc); the returned map covers every source vertex.
/// The full [`zoomout`] runs when neither mesh has more vertices than samples; the source
/// samples must outnumber the final k_N.
pub fn zoomout_sampled(
    c0: MatRef<'_, f64>,
    source: &Eigenbasis,
    target: &Eigenbasis,
    samples: &ZoomOutSamples,
    opts: &ZoomOutOptions,
) -> Result<ZoomOutResult, FmapError> {
    let (ss, st) = (&samples.source, &samples.target);
    if ss.len() >= source.n() && st.len() >= target.n() {
        return zoomout(c0, source, target, opts);
    }
    if opts.step == 0 {
        return Err(FmapError::InvalidOption("ZoomOut step must be >= 1".into()));
    }
    let (fn_, fm) = opts.k_final.unwrap_or((source.k(), target.k()));
    for (which, needed, available) in [("source", fn_, source.k()), ("target", fm, target.k())] {
        if needed == 0 || needed > available {
            return Err(FmapError::BasisSize {
                which,
                needed,
                available,
            });
        }
    }
    if ss.len() <= fn_ || st.is_empty() {
        return Err(FmapError::InvalidOption(format!(
            "ZoomOut on samples needs more source samples ({}) than basis functions ({fn_})",
            ss.len()
        )));
    }
    if let Some(&v) = ss.iter().find(|&&v| v as usize >= source.n()) {
        return Err(FmapError::InvalidOption(format!(
            "source sample {v} out of range"
        )));
    }
    if let Some(&v) = st.iter().find(|&&v| v as usize >= target.n()) {
        return Err(FmapError::InvalidOption(format!(
            "target sample {v} out of range"
        )));
    }
    let mut kn = opts.k0.max(1).min(c0.nrows()).min(fn_);
    let mut km = opts.k0.max(1).min(c0.ncols()).min(fm);
    if let Some((i, j)) =
        (0..kn).find_map(|i| (0..km).find(|&j| !c0[(i, j)].is_finite()).map(|j| (i, j)))
    {
        return Err(FmapError::NonFinite(format!("C entry ({i}, {j})")));
    }
    // Sample rows of both bases at the final sizes; their leading columns serve every size.
    let phi_s = Mat::from_fn(ss.len(), fn_, |i, j| source.evecs[(ss[i] as usize, j)]);
    let phi_t = Mat::from_fn(st.len(), fm, |i, j| target.evecs[(st[i] as usize, j)]);
    let w: Vec<f64> = ss.iter().map(|&v| source.mass[v as usize]).collect();
    let mut c = c0.submatrix(0, 0, kn, km).to_owned();
    let mut iterations = 0;
    let (mut kn_next, mut km_next);
    loop {
        iterations += 1;
        if kn == fn_ && km == fm {
            let map = nn_vertex_map_kernel(
                c.as_ref(),
                source.evecs.subcols(0, kn),
                target.evecs.subcols(0, km),
            );
            return Ok(ZoomOutResult { c, map, iterations });
        }
        kn_next = (kn + opts.step).min(fn_);
        km_next = (km + opts.step).min(fm);
        // NN step of the source samples: against the target samples, and against every target
        // vertex before the final fit (so that C is not limited by the target's sample spacing).
        let last = kn_next == fn_ && km_next == fm;
        let phi_data = if last {
            target.evecs.subcols(0, km)
        } else {
            phi_t.subcols(0, km)
        };
        let mut data = Mat::zeros(phi_data.nrows(), kn);
        faer::linalg::matmul::matmul(
            data.as_mut(),
            Accum::Replace,
            phi_data,
            c.transpose(),
            1.0,
            Par::Seq,
        );
        let nearest = nearest_rows(phi_s.subcols(0, kn), data.as_ref());
        (kn, km) = (kn_next, km_next);
        let image = |i: usize, j: usize| {
            let q = nearest[i] as usize;
            if last {
                target.evecs[(q, j)]
            } else {
                phi_t[(q, j)]
            }
        };
        c = weighted_fit(phi_s.subcols(0, kn), &w, image, km)?;
    }
}

/// `argmin_C |A (X C - Y)|` with `A = diag(w)^(1/2)`: `(X^T W X) C = X^T W Y` (k x k Cholesky);
/// `y(i, j)` is row i of Y (n x km).
fn weighted_fit(
    x: MatRef<'_, f64>,
    w: &[f64],
    y: impl Fn(usize, usize) -> f64,
    km: usize,
) -> Result<Mat<f64>, FmapError> {
    let n = x.nrows();
    let wx = Mat::from_fn(n, x.ncols(), |i, j| w[i] * x[(i, j)]);
    let yy = Mat::from_fn(n, km, y);
    let mut gram = Mat::zeros(x.ncols(), x.ncols());
    faer::linalg::matmul::matmul(
        gram.as_mut(),
        Accum::Replace,
        wx.transpose(),
        x,
        1.0,
        Par::Seq,
    );
    let mut rhs = Mat::zeros(x.ncols(), km);
    faer::linalg::matmul::matmul(
        rhs.as_mut(),
        Accum::Replace,
        wx.transpose(),
        yy.as_ref(),
        1.0,
        Par::Seq,
    );
    let llt = gram.llt(faer::Side::Lower).map_err(|_| {
        FmapError::NonFinite("ZoomOut on samples: the samples' Gram matrix is not positive definite (too few samples)".into())
    })?;
    Ok(llt.solve(rhs))
}
