//! The shared numerical floor, below every numerical module: the one sparse `LL^T`
//! factorisation ([`SparseLlt`], explicit `Par::Seq` kernels, typed [`FactorError`]) and the
//! one component search ([`UnionFind`], [`vertex_components`]) and dense helpers ([`mm`]).
//! Knows nothing of meshes.

pub mod components;
pub mod dense;
pub mod sparse_llt;

pub use components::{UnionFind, vertex_component_roots, vertex_components};
pub use dense::mm;
pub use sparse_llt::{FactorError, SparseLlt, combine};
