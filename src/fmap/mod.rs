//! Functional maps (paper §3.1, Eq. 1-2; DESIGN.md §1): estimation from descriptors, point map
//! <-> functional map, nearest-neighbour conversion, ZoomOut.
//!
//! Convention: a map `T : N -> M` goes from the **source** N to the **target** M, and its
//! functional map `C_T = Phi_N^+ P_T Phi_M` (k_N x k_M) takes coefficients on M to coefficients
//! on N. Descriptor constraints read `C A_M ≈ A_N` with `A_X = Phi_X^+ F_X`.
//!
//! One-call entry points: [`descriptor_functional_map`] (descriptors + Eq. 1), [`nn_vertex_map`],
//! [`pointmap_to_fmap`] / [`surface_map_to_fmap`], [`zoomout`].

pub mod convert;
pub mod estimate;
pub mod orient;
pub mod oriented_zoomout;
pub mod zoomout;

pub use convert::{nearest_rows, nn_vertex_map, pointmap_to_fmap, surface_map_to_fmap};
pub use estimate::{EstimateInfo, EstimateOptions, estimate};
pub use oriented_zoomout::{OrientedZoomOut, OrientedZoomOutOptions, oriented_zoomout};
pub use zoomout::{ZoomOutOptions, ZoomOutResult, ZoomOutSamples, zoomout, zoomout_sampled};

use crate::cancel::CancelToken;
use crate::descriptors::{DescriptorError, DescriptorOptions, Descriptors, compute_descriptors};
use crate::mesh::Mesh;
use crate::spectral::Eigenbasis;
use faer::Mat;
use std::time::Instant;

/// Why a functional-map computation failed. Each variant names the element and the reason.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum FmapError {
    #[error("{which} basis has {available} eigenpairs but {needed} are needed")]
    BasisSize {
        which: &'static str,
        needed: usize,
        available: usize,
    },
    #[error("{which} mesh has {mesh} vertices but its basis has {basis}")]
    BasisMismatch {
        which: &'static str,
        mesh: usize,
        basis: usize,
    },
    #[error("map has {found} entries but the source has {expected} vertices")]
    MapLength { expected: usize, found: usize },
    #[error(
        "source vertex {source_vertex} maps to target vertex {target_vertex}, out of range (target has {n_target})"
    )]
    VertexOutOfRange {
        source_vertex: usize,
        target_vertex: u32,
        n_target: usize,
    },
    #[error(
        "source vertex {source_vertex} maps into face {face}, out of range (target has {n_faces})"
    )]
    FaceOutOfRange {
        source_vertex: usize,
        face: u32,
        n_faces: usize,
    },
    #[error("source has {source_count} descriptors but target has {target_count}")]
    DescriptorCount {
        source_count: usize,
        target_count: usize,
    },
    #[error("descriptor weights have length {found}, expected {expected}")]
    WeightsLength { expected: usize, found: usize },
    #[error("normal equations of row {row} of C are not positive definite")]
    NotPositiveDefinite { row: usize },
    #[error("non-finite value: {0}")]
    NonFinite(String),
    #[error("invalid option: {0}")]
    InvalidOption(String),
    #[error("shape mismatch: {0}")]
    Shape(String),
    #[error("{which} descriptors: {source}")]
    Descriptors {
        which: &'static str,
        #[source]
        source: DescriptorError,
    },
    #[error(transparent)]
    Canceled(#[from] crate::cancel::Canceled),
}

impl FmapError {
    /// Whether this is a cancellation (directly or inside the descriptors).
    pub fn is_canceled(&self) -> bool {
        matches!(
            self,
            FmapError::Canceled(_)
                | FmapError::Descriptors {
                    source: DescriptorError::Canceled(_),
                    ..
                }
        )
    }
}

/// Options of [`descriptor_functional_map`].
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct FmapOptions {
    /// Size k_N of C (rows); `None` = the whole source basis.
    pub k_source: Option<usize>,
    /// Size k_M of C (columns); `None` = the whole target basis.
    pub k_target: Option<usize>,
    pub descriptors: DescriptorOptions,
    /// Eq. (1): commutativity weight and per-descriptor weights D.
    pub estimate: EstimateOptions,
}

/// What [`descriptor_functional_map`] did.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FmapInfo {
    #[serde(flatten)]
    pub estimate: EstimateInfo,
    /// Seconds spent on the descriptors of both meshes.
    pub descriptors_s: f64,
    /// Seconds spent on the projections and the fit.
    pub fit_s: f64,
}

/// Descriptors on both shapes + Eq. (1): the functional map C (k_N x k_M) of the unknown
/// `T : source -> target`. Polls `cancel` between descriptor families, inside the
/// saliency kernel (per vertex), before the projections and before every row of the fit;
/// the error is [`FmapError::is_canceled`] when it was raised.
pub fn descriptor_functional_map(
    source_mesh: &Mesh,
    source_basis: &Eigenbasis,
    target_mesh: &Mesh,
    target_basis: &Eigenbasis,
    opts: &FmapOptions,
    cancel: &CancelToken,
) -> Result<(Mat<f64>, FmapInfo), FmapError> {
    let kn = opts.k_source.unwrap_or(source_basis.k());
    let km = opts.k_target.unwrap_or(target_basis.k());
    for (which, k, b) in [("source", kn, source_basis), ("target", km, target_basis)] {
        if k == 0 || k > b.k() {
            return Err(FmapError::BasisSize {
                which,
                needed: k,
                available: b.k(),
            });
        }
    }
    let t0 = Instant::now();
    let (dn, dm) = both_descriptors(
        source_mesh,
        source_basis,
        target_mesh,
        target_basis,
        &opts.descriptors,
        cancel,
    )?;
    let descriptors_s = t0.elapsed().as_secs_f64();
    cancel.check()?;
    let t1 = Instant::now();
    let an = project(source_basis, kn, dn.values.as_ref());
    let am = project(target_basis, km, dm.values.as_ref());
    let (c, info) = estimate(
        an.as_ref(),
        am.as_ref(),
        &source_basis.evals[..kn],
        &target_basis.evals[..km],
        &opts.estimate,
        cancel,
    )?;
    Ok((
        c,
        FmapInfo {
            estimate: info,
            descriptors_s,
            fit_s: t1.elapsed().as_secs_f64(),
        },
    ))
}

/// Descriptors of both meshes, computed in `rayon::join`. Their projections with [`project`]
/// on the first k basis functions contain those on any smaller basis as leading rows, so one
/// computation serves fits at several sizes. Polls `cancel` (see
/// [`crate::descriptors::compute_descriptors`]).
pub fn both_descriptors(
    source_mesh: &Mesh,
    source_basis: &Eigenbasis,
    target_mesh: &Mesh,
    target_basis: &Eigenbasis,
    opts: &DescriptorOptions,
    cancel: &CancelToken,
) -> Result<(Descriptors, Descriptors), FmapError> {
    let (dn, dm) = rayon::join(
        || compute_descriptors(source_mesh, source_basis, opts, cancel),
        || compute_descriptors(target_mesh, target_basis, opts, cancel),
    );
    let dn = dn.map_err(|source| FmapError::Descriptors {
        which: "source",
        source,
    })?;
    let dm = dm.map_err(|source| FmapError::Descriptors {
        which: "target",
        source,
    })?;
    Ok((dn, dm))
}

/// `Phi[:, :k]^T A F` (k x q), `Par::Seq` GEMM.
pub fn project(basis: &Eigenbasis, k: usize, f: faer::MatRef<'_, f64>) -> Mat<f64> {
    let af = Mat::from_fn(f.nrows(), f.ncols(), |i, j| basis.mass[i] * f[(i, j)]);
    let mut out = Mat::zeros(k, f.ncols());
    faer::linalg::matmul::matmul(
        out.as_mut(),
        faer::Accum::Replace,
        basis.evecs.subcols(0, k).transpose(),
        af.as_ref(),
        1.0,
        faer::Par::Seq,
    );
    out
}

#[cfg(test)]
pub(crate) mod tests;
