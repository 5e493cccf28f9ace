//! Tangent vector-field bases and the operators D_V (paper §4-5; DESIGN.md §2.6-2.7). (Issue 4.)
