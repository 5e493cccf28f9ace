//! The one validation of a job's typed input. `flowmatch match` calls [`validate_input`] through
//! [`super::run`]; the service calls [`check_parts`] at `POST /v1/jobs`, before it loads the
//! meshes, with the stored vertex and face counts. Errors name the offending item and say which
//! part of the input it is ([`InputField`], the service's error code).

use super::{GroundTruth, InitialMap, PipelineError, PipelineInput, PipelineOptions};
use faer::MatRef;

/// Vertex and face counts of a (cleaned) mesh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MeshCounts {
    pub vertices: usize,
    pub faces: usize,
}

/// Which part of a job's input an [`InputError`] is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputField {
    Options,
    InitialMap,
    FunctionalMap,
    YBasis,
    GroundTruth,
}

/// An invalid job input: what is wrong, and where.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct InputError {
    pub field: InputField,
    pub message: String,
}

/// The parts of a job's input that can be checked without the meshes' geometry.
pub struct InputParts<'a> {
    pub options: &'a PipelineOptions,
    pub source: MeshCounts,
    pub target: MeshCounts,
    pub initial_map: Option<&'a InitialMap>,
    pub functional_map: Option<MatRef<'a, f64>>,
    pub y_basis: Option<MatRef<'a, f64>>,
    pub ground_truth: Option<&'a GroundTruth>,
}

/// Checks of the typed input that do not need any computation (see [`check_parts`]).
pub fn validate_input(input: &PipelineInput) -> Result<(), PipelineError> {
    let counts = |m: &crate::mesh::Mesh| MeshCounts {
        vertices: m.n_vertices(),
        faces: m.n_faces(),
    };
    check_parts(&InputParts {
        options: &input.options,
        source: counts(&input.source),
        target: counts(&input.target),
        initial_map: input.initial_map.as_ref(),
        functional_map: input.functional_map.as_ref().map(|c| c.as_ref()),
        y_basis: input.y_basis.as_ref().map(|y| y.as_ref()),
        ground_truth: input.ground_truth.as_ref(),
    })
    .map_err(|e| PipelineError::InvalidInput(e.message))?;
    if let Some(m) = &input.model {
        m.fits(input.options.k, None)
            .map_err(|e| PipelineError::InvalidInput(format!("model: {e}")))?;
        if input.y_basis.is_none() && m.y_basis.len() != m.k * m.p {
            return Err(PipelineError::InvalidInput(
                "model: y_basis does not have k x p entries".into(),
            ));
        }
    }
    Ok(())
}

/// Sizes, ranges and finiteness of every part of a job's input.
pub fn check_parts(p: &InputParts<'_>) -> Result<(), InputError> {
    let o = p.options;
    let (ns, nt) = (p.source.vertices, p.target.vertices);
    let fail = |field, message: String| Err(InputError { field, message });
    use InputField as F;
    if o.k < 2 {
        return fail(
            F::Options,
            format!("options.k = {} must be at least 2", o.k),
        );
    }
    if o.fields == 0 {
        return fail(F::Options, "options.fields must be at least 1".into());
    }
    if !(o.eps.is_finite() && o.eps > 0.0) {
        return fail(
            F::Options,
            format!("options.eps = {} must be a positive number", o.eps),
        );
    }
    let mr = &o.multiresolution;
    if mr.enabled && (mr.vertices < mr.min_vertices(o.k) || mr.above < mr.vertices) {
        return fail(
            F::Options,
            format!(
                "options.multiresolution: vertices = {} must be at least {} (1000 and 4 k) and \
                 at most above = {}",
                mr.vertices,
                mr.min_vertices(o.k),
                mr.above
            ),
        );
    }
    if o.k > ns.min(nt) {
        return fail(
            F::Options,
            format!(
                "options.k = {} exceeds the vertex count (source {ns}, target {nt})",
                o.k
            ),
        );
    }
    if let Some(c) = p.functional_map {
        if c.nrows() != o.k || c.ncols() != o.k {
            return fail(
                F::FunctionalMap,
                format!(
                    "functional_map has shape {} x {} but k = {} needs {} x {}",
                    c.nrows(),
                    c.ncols(),
                    o.k,
                    o.k,
                    o.k
                ),
            );
        }
        if let Some((i, j)) = first_non_finite(c) {
            return fail(
                F::FunctionalMap,
                format!("functional_map[{i}][{j}] is not finite"),
            );
        }
    }
    if let Some(y) = p.y_basis {
        if y.nrows() != o.k || y.ncols() == 0 {
            return fail(
                F::YBasis,
                format!(
                    "y_basis has shape {} x {} but must be k x p with k = {} and p >= 1",
                    y.nrows(),
                    y.ncols(),
                    o.k
                ),
            );
        }
        if let Some((i, j)) = first_non_finite(y) {
            return fail(F::YBasis, format!("y_basis[{i}][{j}] is not finite"));
        }
    }
    if let Some(init) = p.initial_map {
        check_initial_map(init, ns, nt, p.target.faces).map_err(|message| InputError {
            field: F::InitialMap,
            message,
        })?;
    }
    if let Some(gt) = p.ground_truth {
        check_ground_truth(gt, ns, nt).map_err(|message| InputError {
            field: F::GroundTruth,
            message,
        })?;
    }
    Ok(())
}

fn out_of_range(ids: &[u32], bound: usize, what: &str, of: &str) -> Result<(), String> {
    match ids.iter().enumerate().find(|(_, v)| **v as usize >= bound) {
        Some((i, v)) => Err(format!(
            "{what}[{i}] = {v} is out of range ({of} has {bound})"
        )),
        None => Ok(()),
    }
}

fn check_initial_map(init: &InitialMap, ns: usize, nt: usize, nf: usize) -> Result<(), String> {
    match init {
        InitialMap::Vertex { vertex } => {
            if vertex.len() != ns {
                return Err(format!(
                    "initial_map.vertex has {} entries but the source has {ns} vertices",
                    vertex.len()
                ));
            }
            out_of_range(
                vertex,
                nt,
                "initial_map.vertex",
                "the target's vertex count",
            )
        }
        InitialMap::Points { face, bary } => {
            if face.len() != ns || bary.len() != ns {
                return Err(format!(
                    "initial_map has {} faces and {} barycentric triples but the source has {ns} vertices",
                    face.len(),
                    bary.len()
                ));
            }
            out_of_range(face, nf, "initial_map.face", "the target's face count")?;
            for (i, b) in bary.iter().enumerate() {
                let s: f64 = b.iter().sum();
                if !b.iter().all(|x| x.is_finite() && *x >= -1e-9) || (s - 1.0).abs() > 1e-6 {
                    return Err(format!(
                        "initial_map.bary[{i}] = {b:?} is not a barycentric triple (non-negative, sum 1)"
                    ));
                }
            }
            Ok(())
        }
    }
}

fn check_ground_truth(gt: &GroundTruth, ns: usize, nt: usize) -> Result<(), String> {
    match gt {
        GroundTruth::Identity if ns != nt => Err(format!(
            "ground_truth \"identity\" needs equal vertex counts (source {ns}, target {nt})"
        )),
        GroundTruth::Identity => Ok(()),
        GroundTruth::VertexMap(v) => {
            if v.len() != ns {
                return Err(format!(
                    "ground_truth.vertex has {} entries but the source has {ns} vertices",
                    v.len()
                ));
            }
            out_of_range(v, nt, "ground_truth.vertex", "the target's vertex count")
        }
        GroundTruth::Pairs {
            source,
            target,
            target_sym,
        } => {
            if source.len() != target.len()
                || target_sym.as_ref().is_some_and(|s| s.len() != target.len())
            {
                return Err(
                    "ground_truth.source, target (and target_sym) must have equal lengths".into(),
                );
            }
            out_of_range(
                source,
                ns,
                "ground_truth.source",
                "the source's vertex count",
            )?;
            out_of_range(
                target,
                nt,
                "ground_truth.target",
                "the target's vertex count",
            )?;
            match target_sym {
                Some(ts) => out_of_range(
                    ts,
                    nt,
                    "ground_truth.target_sym",
                    "the target's vertex count",
                ),
                None => Ok(()),
            }
        }
    }
}

pub(crate) fn first_non_finite(m: MatRef<'_, f64>) -> Option<(usize, usize)> {
    (0..m.nrows())
        .flat_map(|i| (0..m.ncols()).map(move |j| (i, j)))
        .find(|&(i, j)| !m[(i, j)].is_finite())
}
