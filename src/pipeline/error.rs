//! Why a job failed; `code()` is the stable error code of the service's catalogue.

use crate::cancel::Canceled;
use crate::spectral::SpectralError;

/// Why a job failed. `code()` is the stable error code used by the service.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("invalid input: {0}")]
    InvalidInput(String),
    #[error("an initial map is required: {0}")]
    InitialMapRequired(String),
    #[error(transparent)]
    Spectral(#[from] SpectralError),
    #[error("numerical failure in {stage}: {message}")]
    Numerical {
        stage: &'static str,
        message: String,
    },
    #[error(transparent)]
    Canceled(#[from] Canceled),
}

impl PipelineError {
    pub fn code(&self) -> &'static str {
        match self {
            PipelineError::InvalidInput(_) => "invalid_input",
            PipelineError::InitialMapRequired(_) => "initial_map_required",
            PipelineError::Spectral(SpectralError::Canceled(_)) | PipelineError::Canceled(_) => {
                "canceled"
            }
            PipelineError::Spectral(_) => "numerical_failure",
            PipelineError::Numerical { .. } => "numerical_failure",
        }
    }

    /// A numerical failure of `stage` with `e` as its message.
    pub(crate) fn numerical(stage: &'static str, e: impl std::fmt::Display) -> PipelineError {
        PipelineError::Numerical {
            stage,
            message: e.to_string(),
        }
    }
}
