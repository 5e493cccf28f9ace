//! File formats that are not meshes: NumPy `.npy` arrays, vertex-index lists (`.vts`, ground
//! truths), and the checksummed eigenbasis codec.

pub mod eigenbasis;
pub mod npy;
pub mod vts;
