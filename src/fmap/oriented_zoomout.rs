//! The descriptor functional map a user should get: a small fit of Eq. (1) with the
//! orientation-preserving term of Ren et al. 2018 ([`super::orient`]), refined by ZoomOut
//! ([`super::zoomout`]) to the full bases.
//!
//! Why (issue 13): the full k x k fit of Eq. (1) is under-determined in its high rows, and
//! intrinsic descriptors cannot tell a shape from its mirror image, so on TOSCA-5k animals its
//! nearest-neighbour map had mean error 0.11–0.55 and an unoriented ZoomOut locked onto the
//! left/right-swapped map on most pairs (e.g. cat0→cat1: 0.213 direct, 0.075 allowing flips).
//! With the orientation term at weight 0.1 in a 30 x 30 fit, ZoomOut's mean error on the 8
//! tuning pairs (first test pair of each TOSCA class) fell from 0.109 to 0.025, and on the 8
//! check pairs from 0.195 to 0.032 (`docs/results/orient_weight.md`, which names the commands).
//!
//! Shapes: `C` is k_N x k_M and maps target coefficients to source coefficients (DESIGN.md §1).

use super::orient::{estimate_oriented, orientation_operators};
use super::{
    EstimateOptions, FmapError, ZoomOutOptions, ZoomOutResult, ZoomOutSamples, estimate, project,
    zoomout, zoomout_sampled,
};
use crate::descriptors::{DescriptorOptions, Descriptors};
use crate::mesh::Mesh;
use crate::spectral::Eigenbasis;
use faer::Mat;

/// Options of [`oriented_zoomout`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OrientedZoomOutOptions {
    /// Size K of the initial K x K fit (capped at both bases' k).
    pub fit_k: usize,
    /// Weight of the orientation term (pyFM's `w_orient`, normalised so 1 gives it the
    /// descriptors' weight); 0 = the plain Eq. (1) fit. Chosen on TOSCA-5k, see the module doc.
    pub orient_weight: f64,
    /// ZoomOut from the K x K fit (its `k0` is capped at K).
    pub zoomout: ZoomOutOptions,
}

impl Default for OrientedZoomOutOptions {
    fn default() -> Self {
        OrientedZoomOutOptions {
            fit_k: 30,
            orient_weight: 0.1,
            zoomout: ZoomOutOptions::default(),
        }
    }
}

/// Result of [`oriented_zoomout`].
#[derive(Clone, Debug)]
pub struct OrientedZoomOut {
    /// The initial fit (K x K).
    pub initial: Mat<f64>,
    /// ZoomOut's final C (k_N x k_M) and its vertex map source -> target.
    pub refined: ZoomOutResult,
}

/// Oriented K x K fit of Eq. (1) from the descriptors `dn` (source, n_N x q) and `dm` (target,
/// n_M x q), then ZoomOut to the full bases: on the vertex samples `samples`
/// (`zoomout_sampled`; drawn once by the caller, so that several fits share them) or, with
/// `None`, on every vertex. The orientation operators use the HKS and WKS columns (the first
/// `hks + wks` of `descriptor_options`), as pyFM does.
#[allow(clippy::too_many_arguments)]
pub fn oriented_zoomout(
    source: &Mesh,
    source_basis: &Eigenbasis,
    source_descriptors: &Descriptors,
    target: &Mesh,
    target_basis: &Eigenbasis,
    target_descriptors: &Descriptors,
    descriptor_options: &DescriptorOptions,
    estimate_options: &EstimateOptions,
    opts: &OrientedZoomOutOptions,
    samples: Option<&ZoomOutSamples>,
) -> Result<OrientedZoomOut, FmapError> {
    if !(opts.orient_weight.is_finite() && opts.orient_weight >= 0.0) {
        return Err(FmapError::InvalidOption(format!(
            "orient_weight must be finite and >= 0, got {}",
            opts.orient_weight
        )));
    }
    let k = source_basis.evals.len().min(target_basis.evals.len());
    let kz = opts.fit_k.min(k);
    if kz == 0 {
        return Err(FmapError::InvalidOption("fit_k must be at least 1".into()));
    }
    let an = project(source_basis, kz, source_descriptors.values.as_ref());
    let am = project(target_basis, kz, target_descriptors.values.as_ref());
    let initial = if opts.orient_weight > 0.0 {
        let nspec = (descriptor_options.hks + descriptor_options.wks)
            .min(source_descriptors.values.ncols());
        let (on, om) = rayon::join(
            || {
                orientation_operators(
                    source,
                    source_basis,
                    kz,
                    source_descriptors.values.subcols(0, nspec),
                )
            },
            || {
                orientation_operators(
                    target,
                    target_basis,
                    kz,
                    target_descriptors.values.subcols(0, nspec),
                )
            },
        );
        estimate_oriented(
            an.as_ref(),
            am.as_ref(),
            &source_basis.evals[..kz],
            &target_basis.evals[..kz],
            &on,
            &om,
            estimate_options,
            opts.orient_weight,
        )?
        .0
    } else {
        estimate(
            an.as_ref(),
            am.as_ref(),
            &source_basis.evals[..kz],
            &target_basis.evals[..kz],
            estimate_options,
            &crate::cancel::CancelToken::never(),
        )?
        .0
    };
    let zo = ZoomOutOptions {
        k0: opts.zoomout.k0.min(kz),
        ..opts.zoomout.clone()
    };
    let refined = match samples {
        Some(samples) => {
            zoomout_sampled(initial.as_ref(), source_basis, target_basis, samples, &zo)?
        }
        None => zoomout(initial.as_ref(), source_basis, target_basis, &zo)?,
    };
    Ok(OrientedZoomOut { initial, refined })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cancel::CancelToken;
    use crate::descriptors::compute_descriptors;
    use crate::fmap::tests::{basis, bent_capsule, permutation, permuted};

    /// A bent capsule tapered along its axis (its only symmetry is then the mirror of the bending
    /// plane, which reverses orientation) against a copy with permuted vertex ids: the oriented
    /// fit + ZoomOut must recover the permutation on almost every vertex. A negative weight is
    /// refused.
    #[test]
    fn recovers_a_permutation_of_a_mirror_symmetric_shape() {
        let mut source = bent_capsule();
        for v in &mut source.vertices {
            let s = 1.0 + 0.25 * v[0];
            v[1] *= s;
            v[2] *= s;
        }
        let perm = permutation(source.n_vertices(), 7);
        let target = permuted(&source, &perm);
        let (bn, bm) = (basis(&source, 40), basis(&target, 40));
        let dopts = DescriptorOptions::default();
        let never = CancelToken::never();
        let dn = compute_descriptors(&source, &bn, &dopts, &never).unwrap();
        let dm = compute_descriptors(&target, &bm, &dopts, &never).unwrap();
        let opts = OrientedZoomOutOptions {
            fit_k: 15,
            ..OrientedZoomOutOptions::default()
        };
        let eopts = EstimateOptions::default();
        let r = oriented_zoomout(
            &source, &bn, &dn, &target, &bm, &dm, &dopts, &eopts, &opts, None,
        )
        .unwrap();
        assert_eq!((r.initial.nrows(), r.initial.ncols()), (15, 15));
        assert_eq!((r.refined.c.nrows(), r.refined.c.ncols()), (40, 40));
        let right = (0..source.n_vertices())
            .filter(|&i| r.refined.map[i] == perm[i])
            .count();
        assert!(
            right as f64 >= 0.95 * source.n_vertices() as f64,
            "{right} of {} vertices mapped to their copy",
            source.n_vertices()
        );
        let bad = OrientedZoomOutOptions {
            orient_weight: -1.0,
            ..opts
        };
        assert!(matches!(
            oriented_zoomout(
                &source, &bn, &dn, &target, &bm, &dm, &dopts, &eopts, &bad, None
            ),
            Err(FmapError::InvalidOption(_))
        ));
    }
}
