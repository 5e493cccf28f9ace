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
//! Returns the final C (kn_final x km_final) and the vertex map from it. No sub-sampling.

use super::FmapError;
use super::convert::{nn_vertex_map_kernel, vertex_map_to_fmap_kernel};
use crate::spectral::Eigenbasis;
use faer::{Mat, MatRef};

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
