//! Functional maps (paper §3.1, Eq. 1; DESIGN.md §1): estimation, point map <-> functional map,
//! nearest-neighbour conversion, ZoomOut. (Issue 3.)
