//! The shared numerical floor, below every numerical module and knowing nothing of meshes:
//! - [`sparse`]: the operator type, `sprs::CsMat<f64>` (CSC), assembled from `sprs::TriMat`
//!   triplets ([`assemble`]) and viewed by faer without a copy ([`csc_view`]);
//! - [`sparse_llt`]: the one sparse `LL^T` factorisation ([`SparseLlt`], explicit `Par::Seq`
//!   kernels, typed [`FactorError`]) and [`combine`] (`s L + t A`);
//! - [`dense`]: products ([`mm`], [`dot`]; [`matmul_par`], [`mm_par`] under a thread budget,
//!   bit-identical to the sequential ones), small Cholesky and Cholesky-QR ([`cholesky_upper`],
//!   [`upper_inverse`], [`cholqr_pass`]), the symmetric eigensolver ([`symmetric_evd`]);
//! - [`rng`]: the one seeded generator ([`Rng`]) and the SplitMix64 hash ([`hash_uniform`]);
//! - [`components`]: the one component search ([`UnionFind`], [`vertex_components`]).

pub mod components;
pub mod dense;
pub mod rng;
pub mod sparse;
pub mod sparse_llt;

pub use components::{UnionFind, vertex_component_roots, vertex_components};
pub use dense::{
    cholesky_upper, cholqr_pass, cholqr_pass_par, dot, matmul_par, mm, mm_par, symmetric_evd,
    upper_inverse,
};
pub use rng::{Rng, hash_uniform, splitmix64};
pub use sparse::{assemble, csc_view};
pub use sparse_llt::{FactorError, SparseLlt, combine};
