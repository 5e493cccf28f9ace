//! Options of a matching job (the job's `options` object; every field has a default).

use serde::{Deserialize, Serialize};

/// Which vector-field basis spans the flow's field (issue 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum FieldBasisKind {
    /// Eigen-1-forms of the Hodge Laplacian (Fisher et al. 2007).
    #[default]
    Hodge,
    /// `{grad phi_i, J grad phi_i}` from the Laplace-Beltrami eigenfunctions.
    LaplaceBeltrami,
}

/// How the pipeline chooses between candidate maps of the same pair: BIM's guides, the C the
/// flow follows, and the refinement starts (`pipeline::functional_map`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CandidateChoice {
    /// Every descriptor candidate guides BIM (the one a continuous blend follows best is kept);
    /// the flow's C is the least-energy candidate among those whose point map agrees with T0
    /// within `functional_map::T0_AGREEMENT_SLACK` of the best, and only those start the
    /// refinement.
    #[default]
    T0Agreement,
    /// The least ZoomOut energy alone: the least-energy descriptor candidate guides BIM, the
    /// least-energy candidate is the flow's C, every candidate starts the refinement.
    Energy,
}

/// Options of a matching job; every field has a default (serde `default`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineOptions {
    /// Size of the Laplace-Beltrami basis on both shapes.
    pub k: usize,
    /// Number of vector fields n in the flow basis.
    pub fields: usize,
    /// Regularisation eps of the nuclear norm, Eq. (9).
    pub eps: f64,
    /// Iteration cap of the optimiser.
    pub max_iters: usize,
    pub field_basis: FieldBasisKind,
    /// ZoomOut for the flow's C (`pipeline::functional_map`): the descriptor C is the oriented
    /// 30 x 30 fit refined by ZoomOut, and ZoomOut also runs from C_T0; the candidate with the
    /// smaller ZoomOut energy is used. `false`: the plain k x k fit of Eq. (1). A given C is used
    /// as it is either way.
    pub zoomout: bool,
    /// How candidate maps are chosen between ([`CandidateChoice`]).
    pub choose_by: CandidateChoice,
    /// Compute the metrics (distortion, area ratios, errors when a ground truth is given).
    pub metrics: bool,
    /// Refinement of the flowed map (`crate::refine`); `refine.enabled = false` skips it.
    pub refine: crate::refine::RefineOptions,
    /// Coarse-to-fine matching of large meshes (`pipeline::multires`).
    pub multiresolution: super::MultiresOptions,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        PipelineOptions {
            k: 150,
            fields: 50,
            eps: 1e-3,
            max_iters: 200,
            field_basis: FieldBasisKind::Hodge,
            zoomout: true,
            choose_by: CandidateChoice::T0Agreement,
            metrics: true,
            refine: crate::refine::RefineOptions::default(),
            multiresolution: super::MultiresOptions::default(),
        }
    }
}
