//! File formats that are not meshes: NumPy `.npy` arrays, vertex-map text files.

pub mod npy;
pub mod vts;
