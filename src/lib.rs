//! flowmatch: continuous dense correspondences between non-rigid shapes by vector field flow
//! (Corman, Ovsjanikov, Chambolle, "Continuous Matching via Vector Field Flow", SGP 2015).
//!
//! Layers (DESIGN.md §3): `mesh` (geometry, topology, I/O, validation), `spectral`
//! (Laplace-Beltrami basis), `descriptors`, `fmap` (functional maps), `vectorfield`, `flow`,
//! `metrics`, `bim` (initial maps), `pipeline` (one matching job), `service` (HTTP), `cli`.
//! Numerical modules know nothing of HTTP, files or the database.

pub mod bim;
pub mod cancel;
pub mod cli;
pub mod correspondence;
pub mod descriptors;
pub mod eval;
pub mod flow;
pub mod fmap;
pub mod formats;
pub mod fuzzing;
pub mod learn;
pub mod linalg;
pub mod mesh;
pub mod metrics;
pub mod pipeline;
pub mod refine;
pub mod service;
pub mod spectral;
pub mod vectorfield;
