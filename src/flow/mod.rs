//! Matrix exponential, the objective of Eq. (8)-(9), its optimisation and the flow tracer
//! (paper §5-6; DESIGN.md §2.8-2.9). (Issue 4.)
