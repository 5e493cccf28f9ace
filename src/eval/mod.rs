//! Benchmark evaluation below the CLI (layer 6): dataset layouts and ground truth
//! ([`dataset`]), the maps of the library's methods and external predictions for one pair
//! ([`methods`]), job inputs given as files ([`inputs`]). `flowmatch eval` parses arguments, calls these and prints.

pub mod dataset;
pub mod inputs;
pub mod methods;

pub use dataset::{Layout, dense_gt_and_symmetric, remap_ground_truth};
pub use inputs::{parse_initial_map, remap_initial_map};
pub use methods::{library_maps, read_predictions};
