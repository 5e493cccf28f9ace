//! Matrix exponential, the objective of Eq. (8)-(9), its optimisation and the flow tracer
//! (paper §5-6; DESIGN.md §2.8-2.9). (Issue 4.)
//!
//! - [`expm`]: `exp(A)` (Padé 13 scaling and squaring) and its Fréchet derivative;
//! - [`objective`]: `f(a) = ||(C_T0 exp(sum a_i D_i) - C) Y||_{eps,*}` and its adjoint gradient;
//! - [`lbfgs`]: the minimiser;
//! - [`tracer`]: the flow of a per-face constant field (paper §6).

pub mod expm;
pub mod lbfgs;
pub mod objective;
pub mod tracer;
pub mod untangle;
