//! Geodesic distances and map quality metrics (paper §7; DESIGN.md §2.10). (Issue 5.)
