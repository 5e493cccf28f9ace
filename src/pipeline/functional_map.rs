//! The functional map the flow follows (issue 13, item 2), in two stages around T0:
//!
//! - `descriptors` ([`descriptor_estimate`]): with `options.zoomout` (the default), the
//!   oriented K x K descriptor fit refined by ZoomOut to the full bases
//!   (`fmap::oriented_zoomout`, K = 30, orientation weight 0.1); without it, the plain k x k fit
//!   of Eq. (1). Its point map is BIM's guide.
//! - `functional_map` ([`choose`]): with `options.zoomout`, ZoomOut also runs from C_T0 (the
//!   functional map of T0, which carries T0's orientation), and the candidate with the smaller
//!   ZoomOut energy is handed to the flow. A given C is used as it is.
//!
//! The ZoomOut energy of `(C, T)` is the area-weighted mean over source vertices p of
//! `|Phi_N[p, :k_N] - Phi_M[T(p), :k_M] C^T|^2` (the quantity ZoomOut's point step minimises;
//! C is k_N x k_M, target to source, DESIGN.md §1). It needs no ground truth.

use super::stages::Recorder;
use super::{PipelineError, Stage};
use crate::cancel::Canceled;
use crate::fmap::{
    FmapError, FmapOptions, OrientedZoomOutOptions, ZoomOutOptions, ZoomOutSamples,
    both_descriptors, oriented_zoomout, zoomout_sampled,
};
use crate::mesh::{Mesh, SurfacePoint};
use crate::spectral::Eigenbasis;
use faer::{Mat, MatRef};
use serde::Serialize;
use std::time::Instant;

/// Farthest-point samples per mesh on which both ZoomOuts run (`fmap::zoomout_sampled`); the
/// last point map is computed for every vertex.
pub const ZOOMOUT_SAMPLES: usize = 3000;

/// Where the flow's C comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FmapOrigin {
    /// The job's `functional_map`.
    Given,
    /// The k x k descriptor fit of Eq. (1) (`options.zoomout = false`).
    DescriptorFit,
    /// The oriented descriptor fit refined by ZoomOut.
    OrientedZoomout,
    /// ZoomOut from C_T0, the functional map of T0.
    ZoomoutOfInitialMap,
}

/// One candidate C and its ZoomOut energy (module doc).
#[derive(Clone, Debug, Serialize)]
pub struct FmapCandidate {
    pub origin: FmapOrigin,
    pub zoomout_energy: f64,
}

/// `functional_map` of a result: which C the flow followed, and the candidates compared.
#[derive(Clone, Debug, Serialize)]
pub struct FunctionalMapReport {
    pub chosen: FmapOrigin,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub candidates: Vec<FmapCandidate>,
}

/// A functional map (k_N x k_M) with its point map source vertex -> target vertex.
#[derive(Clone, Debug)]
pub struct Estimate {
    pub origin: FmapOrigin,
    pub c: Mat<f64>,
    pub map: Vec<u32>,
}

fn fmap_error(e: FmapError) -> PipelineError {
    if e.is_canceled() {
        PipelineError::Canceled(Canceled)
    } else {
        PipelineError::numerical("functional_map", e)
    }
}

/// Stage `descriptors`: C from the descriptors, and its point map (module doc).
pub fn descriptor_estimate(
    source: &Mesh,
    basis_n: &Eigenbasis,
    target: &Mesh,
    basis_m: &Eigenbasis,
    zoomout: bool,
    rec: &mut Recorder<'_>,
) -> Result<Estimate, PipelineError> {
    rec.at(Stage::Descriptors, 0.0)?;
    let est = if zoomout {
        let t = Instant::now();
        let fo = FmapOptions::default();
        let (dn, dm) = both_descriptors(
            source,
            basis_n,
            target,
            basis_m,
            &fo.descriptors,
            rec.cancel,
        )
        .map_err(fmap_error)?;
        rec.time("descriptors", t);
        rec.at(Stage::Descriptors, 0.5)?;
        let t = Instant::now();
        let oz = oriented_zoomout(
            source,
            basis_n,
            &dn,
            target,
            basis_m,
            &dm,
            &fo.descriptors,
            &fo.estimate,
            &OrientedZoomOutOptions {
                samples: Some(ZOOMOUT_SAMPLES),
                ..OrientedZoomOutOptions::default()
            },
        )
        .map_err(fmap_error)?;
        rec.time("zoomout", t);
        Estimate {
            origin: FmapOrigin::OrientedZoomout,
            c: oz.refined.c,
            map: oz.refined.map,
        }
    } else {
        let c = super::stages::descriptor_functional_map(source, basis_n, target, basis_m, rec)?;
        let map = super::stages::nn_baseline(c.as_ref(), basis_n, basis_m, rec)?;
        Estimate {
            origin: FmapOrigin::DescriptorFit,
            c,
            map,
        }
    };
    rec.report(Stage::Descriptors, 1.0);
    Ok(est)
}

/// The ZoomOut energy of `(c, map)` (module doc); `c` is k_N x k_M.
pub fn zoomout_energy(
    c: MatRef<'_, f64>,
    map: &[u32],
    basis_n: &Eigenbasis,
    basis_m: &Eigenbasis,
) -> f64 {
    let (kn, km) = (c.nrows(), c.ncols());
    let (phi_n, phi_m) = (basis_n.evecs.as_ref(), basis_m.evecs.as_ref());
    let mut total = 0.0;
    let mut area = 0.0;
    let mut row = vec![0.0; kn];
    for (p, &q) in map.iter().enumerate() {
        let q = q as usize;
        row.iter_mut().for_each(|x| *x = 0.0);
        for j in 0..km {
            let v = phi_m[(q, j)];
            for (i, r) in row.iter_mut().enumerate() {
                *r += c[(i, j)] * v;
            }
        }
        let d: f64 = (0..kn).map(|i| (phi_n[(p, i)] - row[i]).powi(2)).sum();
        total += basis_n.mass[p] * d;
        area += basis_n.mass[p];
    }
    if area > 0.0 { total / area } else { f64::NAN }
}

/// Stage `functional_map`: the C the flow follows (module doc). `c_t0` is T0's functional map
/// (k x k). Returns the chosen estimate and the report.
#[allow(clippy::too_many_arguments)]
pub fn choose(
    source: &Mesh,
    target: &Mesh,
    descriptor: Estimate,
    c_t0: MatRef<'_, f64>,
    basis_n: &Eigenbasis,
    basis_m: &Eigenbasis,
    zoomout_enabled: bool,
    rec: &mut Recorder<'_>,
) -> Result<(Estimate, FunctionalMapReport), PipelineError> {
    rec.at(Stage::FunctionalMap, 0.0)?;
    if !zoomout_enabled || descriptor.origin == FmapOrigin::Given {
        let report = FunctionalMapReport {
            chosen: descriptor.origin,
            candidates: Vec::new(),
        };
        rec.report(Stage::FunctionalMap, 1.0);
        return Ok((descriptor, report));
    }
    let t = Instant::now();
    let samples = ZoomOutSamples::farthest(source, target, ZOOMOUT_SAMPLES);
    let z = zoomout_sampled(c_t0, basis_n, basis_m, &samples, &ZoomOutOptions::default())
        .map_err(fmap_error)?;
    rec.time("zoomout_t0", t);
    let from_t0 = Estimate {
        origin: FmapOrigin::ZoomoutOfInitialMap,
        c: z.c,
        map: z.map,
    };
    rec.cancel.check()?;
    let candidates: Vec<FmapCandidate> = [&descriptor, &from_t0]
        .iter()
        .map(|e| FmapCandidate {
            origin: e.origin,
            zoomout_energy: zoomout_energy(e.c.as_ref(), &e.map, basis_n, basis_m),
        })
        .collect();
    // Ties (and NaN) keep the descriptor estimate.
    let chosen = if candidates[1].zoomout_energy < candidates[0].zoomout_energy {
        from_t0
    } else {
        descriptor
    };
    rec.report(Stage::FunctionalMap, 1.0);
    let report = FunctionalMapReport {
        chosen: chosen.origin,
        candidates,
    };
    Ok((chosen, report))
}

/// T0's functional map C_T0 = Phi_N^+ P_T0 Phi_M (k x k).
pub fn initial_map_fmap(
    t0_points: &[SurfacePoint],
    target: &Mesh,
    basis_n: &Eigenbasis,
    basis_m: &Eigenbasis,
    k: usize,
) -> Result<Mat<f64>, PipelineError> {
    crate::fmap::surface_map_to_fmap(t0_points, target, basis_n, basis_m, k, k)
        .map_err(|e| PipelineError::InvalidInput(format!("initial_map: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cancel::CancelToken;
    use crate::spectral::{EigenOptions, compute_eigenbasis};

    #[test]
    fn zoomout_energy_is_zero_for_the_identity_and_grows_with_a_wrong_map() {
        let m = crate::mesh::generate::ellipsoid(2, [1.2, 0.8, 0.6]);
        let b =
            compute_eigenbasis(&m, 12, &EigenOptions::default(), &CancelToken::never()).unwrap();
        let id: Vec<u32> = (0..m.n_vertices() as u32).collect();
        let c = Mat::<f64>::identity(12, 12);
        let e0 = zoomout_energy(c.as_ref(), &id, &b, &b);
        assert!(e0.abs() < 1e-20, "{e0}");
        // An independent value: one source vertex mapped elsewhere adds
        // a_p |Phi[p] - Phi[q]|^2 / area.
        let mut wrong = id.clone();
        wrong[0] = 5;
        let e1 = zoomout_energy(c.as_ref(), &wrong, &b, &b);
        let d: f64 = (0..12)
            .map(|i| (b.evecs[(0, i)] - b.evecs[(5, i)]).powi(2))
            .sum();
        let area: f64 = b.mass.iter().sum();
        assert!((e1 - b.mass[0] * d / area).abs() < 1e-12 * (1.0 + e1));
    }
}
