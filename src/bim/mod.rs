//! Blended Intrinsic Maps (Kim, Lipman, Funkhouser, SIGGRAPH 2011): the continuous initial map
//! T0 when the user has none. (Issue 7.)

pub mod flatten;
pub mod geodesic;
pub mod locate;
pub mod mobius;

/// Why BIM failed.
#[derive(Debug, thiserror::Error)]
pub enum BimError {
    #[error("{mesh} mesh is not a closed genus-0 surface: {reason}")]
    NotGenusZero { mesh: &'static str, reason: String },
    #[error("numerical failure: {0}")]
    Numerical(String),
    #[error("canceled")]
    Canceled,
}
