//! The body of `POST /v1/jobs`, its validation against the stored meshes, and its conversion to
//! [`PipelineInput`]. Unknown fields are refused everywhere. Indices are 0-based and refer to the
//! *cleaned* meshes (the vertex and face counts reported by `GET /v1/meshes/{id}`).

use super::config::JobLimits;
use super::errors::{ApiError, Code};
use crate::learn::model::Model;
use crate::mesh::Mesh;
use crate::pipeline::{GroundTruth, InitialMap, PipelineInput, PipelineOptions};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct JobRequest {
    /// Id of the source mesh N.
    pub source: String,
    /// Id of the target mesh M.
    pub target: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_map: Option<InitialMapJson>,
    /// Functional map C (k x k, list of rows) mapping target coefficients to source coefficients.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub functional_map: Option<Vec<Vec<f64>>>,
    /// Y of Eq. (8) (k x p, list of k rows), as `flowmatch match --y-basis`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y_basis: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_truth: Option<GroundTruthJson>,
    /// Id of an uploaded model (`/v1/models`): C is the fit of Eq. (2) with its weights D
    /// (unless `functional_map` is given) and Y_p its subspace (unless `y_basis` is given), as
    /// `flowmatch match --model`; `options.k` must be the model's k.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub options: Option<PipelineOptions>,
}

/// Only the `options` of a stored job request (the job view must not parse the maps).
#[derive(Deserialize)]
pub struct StoredOptions {
    #[serde(default)]
    pub options: Option<PipelineOptions>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum InitialMapJson {
    Vertex(VertexMap),
    Points(PointsMap),
}

/// One target vertex per source vertex.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct VertexMap {
    pub vertex: Vec<u32>,
}

/// One target surface point (face, barycentric weights) per source vertex.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PointsMap {
    pub face: Vec<u32>,
    pub bary: Vec<[f64; 3]>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum GroundTruthJson {
    /// `"identity"`: source vertex i corresponds to target vertex i.
    Named(GroundTruthName),
    Vertex(VertexMap),
    Pairs(PairsJson),
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum GroundTruthName {
    Identity,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PairsJson {
    pub source: Vec<u32>,
    pub target: Vec<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_sym: Option<Vec<u32>>,
}

/// The body of a training job (`POST /v1/models` with `application/json`): learn a model
/// (`crate::learn::train`) from uploaded meshes with known maps, every ordered pair of them.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrainRequest {
    /// Ids of the training meshes (2 to [`MAX_TRAINING_MESHES`]).
    pub meshes: Vec<String>,
    pub ground_truth: TrainGroundTruth,
    /// Basis size (C is k x k); a job using the model must ask for the same k.
    #[serde(default = "default_train_k")]
    pub k: usize,
    /// Dimension of Y_p.
    #[serde(default = "default_train_p")]
    pub p: usize,
    /// One weight per descriptor family instead of one per column.
    #[serde(default)]
    pub per_family: bool,
    /// alpha, regularisation, max_iters, gtol of the learning (`learn::LearnOptions`; defaults
    /// as `flowmatch learn`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learn: Option<crate::learn::LearnOptions>,
}

/// A model's description as the API shows it (`GET /v1/models/{id}`, stored in its row): the
/// model without Y_p (k x p numbers, which the file holds), with D kept.
pub fn model_summary(model: &Model) -> serde_json::Value {
    let mut v = serde_json::to_value(model).unwrap_or_default();
    if let serde_json::Value::Object(o) = &mut v {
        o.remove("y_basis");
    }
    v
}

/// Most meshes of one training job (the pairs grow as its square).
pub const MAX_TRAINING_MESHES: usize = 16;

fn default_train_k() -> usize {
    150
}

fn default_train_p() -> usize {
    70
}

/// The known maps of a training job.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum TrainGroundTruth {
    /// `"identity"`: the meshes share their vertices (vertex i of each corresponds).
    Named(GroundTruthName),
    /// One list per mesh, all of one length: entry l of every list is the vertex of that mesh
    /// at the same point of a common template (the `.vts` files of TOSCA and FAUST, 0-based).
    Template(TemplateMaps),
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TemplateMaps {
    pub template: Vec<Vec<u32>>,
}

impl TrainRequest {
    /// The learning options with `groups` left to the training (`per_family`).
    pub fn learn_options(&self) -> crate::learn::LearnOptions {
        crate::learn::LearnOptions {
            groups: None,
            ..self.learn.clone().unwrap_or_default()
        }
    }

    /// Checks against the meshes' counts and the service's limits, before any work: sizes and
    /// ranges of the maps, k and p, the options, and the memory of the shapes' bases.
    pub fn validate(&self, counts: &[Counts], l: &JobLimits) -> Result<(), ApiError> {
        let bad = |code, m: String| Err(ApiError::new(code, m));
        let n = self.meshes.len();
        if !(2..=MAX_TRAINING_MESHES).contains(&n) {
            return bad(
                Code::InvalidRequest,
                format!("meshes has {n} ids; a training job takes 2 to {MAX_TRAINING_MESHES}"),
            );
        }
        match &self.ground_truth {
            TrainGroundTruth::Named(GroundTruthName::Identity) => {
                if let Some(i) = counts.iter().position(|c| c.vertices != counts[0].vertices) {
                    return bad(
                        Code::InvalidGroundTruth,
                        format!(
                            "identity needs meshes of one vertex count: meshes[0] has {}, \
                             meshes[{i}] has {}",
                            counts[0].vertices, counts[i].vertices
                        ),
                    );
                }
            }
            TrainGroundTruth::Template(t) => {
                if t.template.len() != n {
                    return bad(
                        Code::InvalidGroundTruth,
                        format!("template has {} lists for {n} meshes", t.template.len()),
                    );
                }
                let len = t.template[0].len();
                if len == 0 {
                    return bad(Code::InvalidGroundTruth, "template[0] is empty".into());
                }
                for (i, (list, c)) in t.template.iter().zip(counts).enumerate() {
                    if list.len() != len {
                        return bad(
                            Code::InvalidGroundTruth,
                            format!(
                                "template[{i}] has {} entries but template[0] has {len}",
                                list.len()
                            ),
                        );
                    }
                    if let Some((l, v)) = list
                        .iter()
                        .enumerate()
                        .find(|(_, v)| **v as usize >= c.vertices)
                    {
                        return bad(
                            Code::InvalidGroundTruth,
                            format!(
                                "template[{i}][{l}] = {v} is out of range (meshes[{i}] has {} \
                                 vertices)",
                                c.vertices
                            ),
                        );
                    }
                }
            }
        }
        let min_n = counts.iter().map(|c| c.vertices).min().unwrap_or(0);
        if self.k < 3 || self.k > min_n {
            return bad(
                Code::InvalidOptions,
                format!(
                    "k = {} must be in 3..={min_n} (the fewest vertices)",
                    self.k
                ),
            );
        }
        if self.p == 0 || self.p > self.k {
            return bad(
                Code::InvalidOptions,
                format!("p = {} must be in 1..={}", self.p, self.k),
            );
        }
        if self.learn.as_ref().is_some_and(|l| l.groups.is_some()) {
            return bad(
                Code::InvalidOptions,
                "learn.groups is not an option here: per_family ties the weights of a family"
                    .into(),
            );
        }
        let o = self.learn_options();
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        if ![o.alpha, o.regularisation, o.gtol].into_iter().all(ok) {
            return bad(
                Code::InvalidOptions,
                "learn.alpha, learn.regularisation and learn.gtol must be finite and >= 0".into(),
            );
        }
        if self.k > l.max_k {
            return bad(
                Code::JobTooLarge,
                format!(
                    "k = {} exceeds this service's limit of {} (--max-k)",
                    self.k, l.max_k
                ),
            );
        }
        if o.max_iters > l.max_iters {
            return bad(
                Code::JobTooLarge,
                format!(
                    "learn.max_iters = {} exceeds this service's limit of {} (--max-iters)",
                    o.max_iters, l.max_iters
                ),
            );
        }
        // Every shape's basis is kept, as in a matching job (JobLimits::estimate_bytes).
        let kf = self.k as f64;
        let bytes: f64 = counts
            .iter()
            .map(|c| {
                let v = c.vertices as f64;
                let basis = if v < 2.0 * kf + 24.0 {
                    3.0 * v * v
                } else {
                    v * (3.0 * kf + 24.0)
                };
                8.0 * (basis + 64.0 * (c.vertices + c.faces) as f64)
            })
            .sum();
        if bytes > l.max_job_bytes as f64 {
            return bad(
                Code::JobTooLarge,
                format!(
                    "the training job would need about {:.1} GiB ({n} meshes, k = {}); this \
                     service's limit is {:.1} GiB (--max-job-bytes)",
                    bytes / GIB,
                    self.k,
                    l.max_job_bytes as f64 / GIB
                ),
            );
        }
        Ok(())
    }

    /// The dense known maps of every ordered pair of the (cleaned) `meshes`, in the order of
    /// `self.meshes` (`validate` has passed); template points are extended to every vertex by
    /// the nearest covered vertex (`eval::dataset::dense_ground_truth`).
    pub fn known_maps(
        &self,
        meshes: &[&Mesh],
    ) -> Result<Vec<crate::learn::train::KnownMap>, String> {
        let mut out = Vec::new();
        for (i, s) in meshes.iter().enumerate() {
            for j in 0..meshes.len() {
                if i == j {
                    continue;
                }
                let gt = match &self.ground_truth {
                    TrainGroundTruth::Named(GroundTruthName::Identity) => GroundTruth::Identity,
                    TrainGroundTruth::Template(t) => GroundTruth::Pairs {
                        source: t.template[i].clone(),
                        target: t.template[j].clone(),
                        target_sym: None,
                    },
                };
                let (map, _) = crate::eval::dataset::dense_ground_truth(&gt, s)
                    .map_err(|e| format!("meshes[{i}] -> meshes[{j}]: {e}"))?;
                out.push(crate::learn::train::KnownMap {
                    source: i,
                    target: j,
                    map,
                });
            }
        }
        Ok(out)
    }
}

const GIB: f64 = (1u64 << 30) as f64;

impl JobLimits {
    /// Estimated peak memory in bytes of a job on meshes of counts `s`, `t` (f64: no overflow
    /// for any request). Per mesh of n vertices and f faces (e ~ 1.5 f edges), the terms that
    /// grow with the options: the basis and the block Lanczos workspace, 8 n (3k + 24) (or the
    /// dense solver's 3 n^2 doubles when n < 2k + 24, where the pipeline picks it); on the
    /// target, the `fields` Hodge fields (3 doubles per face each) and their edge-space solve
    /// (3 e doubles each), and the operators D_V (`fields` k x k matrices); plus a fixed
    /// 64 doubles per vertex and face for the meshes, geometry and maps.
    /// The counts the coarse-to-fine path (`pipeline::multires`) would run a job on, when its
    /// options apply to these meshes: a mesh above `above` vertices is simplified to about
    /// `vertices` (faces in the same proportion), a smaller one is kept. `None`: full
    /// resolution.
    /// Options the pipeline refuses (`vertices` below `min_vertices(k)`) give `None`.
    pub fn coarse_counts(
        s: Counts,
        t: Counts,
        k: usize,
        o: &crate::pipeline::MultiresOptions,
    ) -> Option<(Counts, Counts)> {
        let off = !o.enabled || o.vertices < o.min_vertices(k) || o.vertices > o.above;
        if off || (s.vertices <= o.above && t.vertices <= o.above) {
            return None;
        }
        let coarse = |c: Counts| {
            if c.vertices <= o.above {
                return c;
            }
            let ratio = c.faces as f64 / c.vertices.max(1) as f64;
            Counts {
                vertices: o.vertices,
                faces: (ratio * o.vertices as f64).ceil() as usize,
            }
        };
        Some((coarse(s), coarse(t)))
    }

    /// [`Self::estimate_bytes`] of a coarse-to-fine job: the stages' terms on the coarse counts
    /// `cs`, `ct`, plus the fixed per-element term and the metrics' two heat-method factors
    /// (~ 64 doubles per vertex each, as measured: 640 MiB for a 200k pair) on the input
    /// meshes `s`, `t`. If simplification fails at run time the job runs at full resolution
    /// (with a warning) and may need [`Self::estimate_bytes`] instead.
    pub fn estimate_multires_bytes(
        s: Counts,
        t: Counts,
        cs: Counts,
        ct: Counts,
        k: usize,
        fields: usize,
    ) -> f64 {
        let fine = |c: Counts| (64 * (c.vertices + c.faces) + 128 * c.vertices) as f64;
        Self::estimate_bytes(cs, ct, k, fields) + 8.0 * (fine(s) + fine(t))
    }

    pub fn estimate_bytes(s: Counts, t: Counts, k: usize, fields: usize) -> f64 {
        let (k, fields) = (k as f64, fields as f64);
        let basis = |c: Counts| {
            let n = c.vertices as f64;
            if n < 2.0 * k + 24.0 {
                3.0 * n * n
            } else {
                n * (3.0 * k + 24.0)
            }
        };
        let f = t.faces as f64;
        let field_basis = fields * (3.0 * f + 3.0 * 1.5 * f) + fields * k * k;
        let fixed = 64.0 * (s.vertices + s.faces + t.vertices + t.faces) as f64;
        8.0 * (basis(s) + basis(t) + field_basis + fixed)
    }
}

/// Vertex and face counts of a stored (cleaned) mesh.
pub type Counts = crate::pipeline::MeshCounts;

/// The typed maps of a request: initial map, C, Y and ground truth.
struct TypedMaps {
    initial_map: Option<InitialMap>,
    functional_map: Option<faer::Mat<f64>>,
    y_basis: Option<faer::Mat<f64>>,
    ground_truth: Option<GroundTruth>,
}

/// `rows` (a list of rows) as a matrix, or the first row whose length differs from row 0's.
fn rows_to_mat(rows: &[Vec<f64>], name: &str, code: Code) -> Result<faer::Mat<f64>, ApiError> {
    let p = rows.first().map_or(0, |r| r.len());
    if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != p) {
        return Err(ApiError::new(
            code,
            format!("{name}[{i}] has {} entries but {name}[0] has {p}", r.len()),
        ));
    }
    Ok(faer::Mat::from_fn(rows.len(), p, |i, j| rows[i][j]))
}

impl JobRequest {
    pub fn options(&self) -> PipelineOptions {
        self.options.clone().unwrap_or_default()
    }

    fn typed_maps(&self) -> Result<TypedMaps, ApiError> {
        let initial_map = self.initial_map.as_ref().map(|m| match m {
            InitialMapJson::Vertex(v) => InitialMap::Vertex {
                vertex: v.vertex.clone(),
            },
            InitialMapJson::Points(p) => InitialMap::Points {
                face: p.face.clone(),
                bary: p.bary.clone(),
            },
        });
        let functional_map = self
            .functional_map
            .as_ref()
            .map(|c| rows_to_mat(c, "functional_map", Code::InvalidFunctionalMap))
            .transpose()?;
        let y_basis = self
            .y_basis
            .as_ref()
            .map(|y| rows_to_mat(y, "y_basis", Code::InvalidYBasis))
            .transpose()?;
        let ground_truth = self.ground_truth.as_ref().map(|g| match g {
            GroundTruthJson::Named(GroundTruthName::Identity) => GroundTruth::Identity,
            GroundTruthJson::Vertex(v) => GroundTruth::VertexMap(v.vertex.clone()),
            GroundTruthJson::Pairs(p) => GroundTruth::Pairs {
                source: p.source.clone(),
                target: p.target.clone(),
                target_sym: p.target_sym.clone(),
            },
        });
        Ok(TypedMaps {
            initial_map,
            functional_map,
            y_basis,
            ground_truth,
        })
    }

    /// Check sizes and ranges against the meshes' counts: the pipeline's own validation
    /// ([`crate::pipeline::check_parts`]), its field mapped to the error code.
    pub fn validate(&self, s: Counts, t: Counts) -> Result<(), ApiError> {
        use crate::pipeline::{InputField, InputParts, check_parts};
        let maps = self.typed_maps()?;
        let options = self.options();
        check_parts(&InputParts {
            options: &options,
            source: s,
            target: t,
            initial_map: maps.initial_map.as_ref(),
            functional_map: maps.functional_map.as_ref().map(|c| c.as_ref()),
            y_basis: maps.y_basis.as_ref().map(|y| y.as_ref()),
            ground_truth: maps.ground_truth.as_ref(),
        })
        .map_err(|e| {
            let code = match e.field {
                InputField::Options => Code::InvalidOptions,
                InputField::InitialMap => Code::InvalidInitialMap,
                InputField::FunctionalMap => Code::InvalidFunctionalMap,
                InputField::YBasis => Code::InvalidYBasis,
                InputField::GroundTruth => Code::InvalidGroundTruth,
            };
            ApiError::new(code, e.message)
        })
    }

    /// The service's limits ([`JobLimits`]): option caps, then the memory estimate, checked
    /// from the counts alone (nothing is allocated or computed). `Err` is 422 `job_too_large`
    /// naming the limit and its flag.
    pub fn check_limits(&self, s: Counts, t: Counts, l: &JobLimits) -> Result<(), ApiError> {
        let o = self.options();
        let too_large = |m: String| Err(ApiError::new(Code::JobTooLarge, m));
        for (name, value, max, flag) in [
            ("k", o.k, l.max_k, "--max-k"),
            ("fields", o.fields, l.max_fields, "--max-fields"),
            ("max_iters", o.max_iters, l.max_iters, "--max-iters"),
        ] {
            if value > max {
                return too_large(format!(
                    "options.{name} = {value} exceeds this service's limit of {max} ({flag})"
                ));
            }
        }
        let in_full_bases =
            self.functional_map.is_some() || self.y_basis.is_some() || self.model.is_some();
        let coarse = (!in_full_bases)
            .then(|| JobLimits::coarse_counts(s, t, o.k, &o.multiresolution))
            .flatten();
        let bytes = match coarse {
            Some((cs, ct)) => JobLimits::estimate_multires_bytes(s, t, cs, ct, o.k, o.fields),
            None => JobLimits::estimate_bytes(s, t, o.k, o.fields),
        };
        if bytes > l.max_job_bytes as f64 {
            let path = match coarse {
                Some((cs, ct)) => format!(
                    ", run coarse-to-fine on about {} / {} vertices",
                    cs.vertices, ct.vertices
                ),
                None => String::new(),
            };
            return too_large(format!(
                "the job would need about {:.1} GiB (source {} vertices, target {} vertices, \
                 k = {}, fields = {}{path}); this service's limit is {:.1} GiB \
                 (--max-job-bytes)",
                bytes / GIB,
                s.vertices,
                t.vertices,
                o.k,
                o.fields,
                l.max_job_bytes as f64 / GIB
            ));
        }
        Ok(())
    }

    /// The pipeline input for the loaded (cleaned) meshes and the job's model (the one `model`
    /// names, read from its file); [`JobRequest::validate`] has passed.
    pub fn to_input(
        &self,
        source: Arc<Mesh>,
        target: Arc<Mesh>,
        model: Option<Arc<Model>>,
    ) -> Result<PipelineInput, ApiError> {
        let maps = self.typed_maps()?;
        Ok(PipelineInput {
            source,
            target,
            initial_map: maps.initial_map,
            functional_map: maps.functional_map,
            y_basis: maps.y_basis,
            model,
            ground_truth: maps.ground_truth,
            options: self.options(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: Counts = Counts {
        vertices: 5,
        faces: 6,
    };

    fn req(extra: serde_json::Value) -> Result<JobRequest, serde_json::Error> {
        let mut v = serde_json::json!({"source": "a", "target": "b", "options": {"k": 3}});
        for (k, x) in extra.as_object().unwrap() {
            v[k] = x.clone();
        }
        serde_json::from_value(v)
    }

    #[test]
    fn validation_names_the_offending_entry() {
        let ok = req(serde_json::json!({"initial_map": {"vertex": [0, 1, 2, 3, 4]}})).unwrap();
        ok.validate(S, S).unwrap();
        let short = req(serde_json::json!({"initial_map": {"vertex": [0, 1]}})).unwrap();
        let e = short.validate(S, S).unwrap_err();
        assert_eq!(e.code, Code::InvalidInitialMap);
        assert!(e.detail.contains("2 entries"), "{}", e.detail);
        let oob = req(serde_json::json!({"initial_map": {"vertex": [0, 1, 2, 3, 9]}})).unwrap();
        let e = oob.validate(S, S).unwrap_err();
        assert!(e.detail.contains("[4] = 9"), "{}", e.detail);
        let pts =
            req(serde_json::json!({"initial_map": {"face": vec![0; 5], "bary": vec![[0.5, 0.5, 0.5]; 5]}}))
                .unwrap();
        assert_eq!(
            pts.validate(S, S).unwrap_err().code,
            Code::InvalidInitialMap
        );
        let c = req(serde_json::json!({"functional_map": [[1.0, 0.0], [0.0, 1.0]]})).unwrap();
        assert_eq!(
            c.validate(S, S).unwrap_err().code,
            Code::InvalidFunctionalMap
        );
        let big_k = req(serde_json::json!({"options": {"k": 6}})).unwrap();
        assert_eq!(big_k.validate(S, S).unwrap_err().code, Code::InvalidOptions);
        let gt = req(serde_json::json!({"ground_truth": {"source": [0], "target": [5]}})).unwrap();
        assert_eq!(
            gt.validate(S, S).unwrap_err().code,
            Code::InvalidGroundTruth
        );
        let id = req(serde_json::json!({"ground_truth": "identity"})).unwrap();
        id.validate(S, S).unwrap();
        // y_basis: k = 3 rows of p entries.
        let y = req(serde_json::json!({"y_basis": [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]})).unwrap();
        y.validate(S, S).unwrap();
        for (bad_y, needle) in [
            (serde_json::json!([[1.0], [0.0]]), "shape 2 x 1"),
            (serde_json::json!([[], [], []]), "shape 3 x 0"),
            (
                serde_json::json!([[1.0, 0.0], [0.0], [0.0, 1.0]]),
                "y_basis[1] has 1",
            ),
        ] {
            let r = req(serde_json::json!({ "y_basis": bad_y })).unwrap();
            let e = r.validate(S, S).unwrap_err();
            assert_eq!(e.code, Code::InvalidYBasis);
            assert!(e.detail.contains(needle), "{}", e.detail);
        }
    }

    #[test]
    fn y_basis_reaches_the_pipeline_input_as_k_by_p() {
        let r = req(serde_json::json!({"y_basis": [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]})).unwrap();
        let m = Arc::new(crate::mesh::generate::icosphere(0));
        let input = r.to_input(m.clone(), m, None).unwrap();
        let y = input.y_basis.unwrap();
        assert_eq!((y.nrows(), y.ncols()), (3, 2));
        assert_eq!(y[(2, 1)], 6.0);
        assert_eq!(y[(1, 0)], 3.0);
        // The options-only view of a stored request ignores the maps.
        let stored = serde_json::to_string(&r).unwrap();
        let o: StoredOptions = serde_json::from_str(&stored).unwrap();
        assert_eq!(o.options.unwrap().k, 3);
    }

    /// Caps and the memory estimate refuse before any work, naming the limit; the estimate is
    /// checked against a hand count and stays finite for absurd requests.
    #[test]
    fn limits_name_the_cap_or_the_memory_estimate() {
        let l = JobLimits::default();
        let small = Counts {
            vertices: 2000,
            faces: 3996,
        };
        let ok = req(serde_json::json!({"options": {"k": 100, "fields": 50}})).unwrap();
        ok.check_limits(small, small, &l).unwrap();
        for (opts, needle) in [
            (
                serde_json::json!({"k": 501}),
                "options.k = 501 exceeds this service's limit of 500 (--max-k)",
            ),
            (
                serde_json::json!({"fields": 100000000000u64}),
                "options.fields = 100000000000 exceeds this service's limit of 1000 (--max-fields)",
            ),
            (serde_json::json!({"max_iters": 10001}), "(--max-iters)"),
        ] {
            let r = req(serde_json::json!({ "options": opts })).unwrap();
            let e = r.check_limits(small, small, &l).unwrap_err();
            assert_eq!(e.code, Code::JobTooLarge);
            assert!(e.detail.contains(needle), "{}", e.detail);
        }
        // k near n on a 200k-vertex mesh: the dense solver's 3 n^2 doubles, ~1 TB.
        let big = Counts {
            vertices: 200_000,
            faces: 399_996,
        };
        let near = req(serde_json::json!({"options": {"k": 450}})).unwrap();
        near.check_limits(big, big, &l).unwrap();
        let l2 = JobLimits {
            max_k: 250_000,
            ..JobLimits::default()
        };
        let r = req(serde_json::json!({"options": {"k": 199_990}})).unwrap();
        let e = r.check_limits(big, big, &l2).unwrap_err();
        assert_eq!(e.code, Code::JobTooLarge);
        assert!(e.detail.contains("(--max-job-bytes)"), "{}", e.detail);
        // Hand count for k = 10, fields = 5 on 100-vertex, 196-face meshes (sparse path:
        // 100 >= 2 * 10 + 24): bases 2 * 100 * 54, fields 5 * 196 * 7.5 + 5 * 100, fixed
        // 64 * 592.
        let c = Counts {
            vertices: 100,
            faces: 196,
        };
        let want = 8.0 * (2.0 * 100.0 * 54.0 + 5.0 * 196.0 * 7.5 + 500.0 + 64.0 * 592.0);
        assert_eq!(JobLimits::estimate_bytes(c, c, 10, 5), want);
        // A 1M-vertex pair: at full resolution about 14 GiB, refused at the default 8 GiB;
        // coarse-to-fine (the default) 12,500 coarse vertices plus the fine meshes' terms.
        let huge = Counts {
            vertices: 1_000_000,
            faces: 1_999_996,
        };
        let (cs, ct) = JobLimits::coarse_counts(huge, huge, 150, &Default::default())
            .expect("a 1M mesh is simplified");
        assert_eq!((cs.vertices, cs.faces), (12_500, 25_000));
        assert_eq!(ct, cs);
        let multires = JobLimits::estimate_multires_bytes(huge, huge, cs, ct, 150, 50);
        let fine = 8.0 * 2.0 * (64.0 * 2_999_996.0 + 128.0 * 1e6);
        assert_eq!(multires, JobLimits::estimate_bytes(cs, ct, 150, 50) + fine);
        assert!(JobLimits::estimate_bytes(huge, huge, 150, 50) > l.max_job_bytes as f64);
        let default_job = req(serde_json::json!({})).unwrap();
        default_job.check_limits(huge, huge, &l).unwrap();
        for body in [
            serde_json::json!({"options": {"multiresolution": {"enabled": false}}}),
            serde_json::json!({"functional_map": [[1.0]]}),
        ] {
            let e = req(body).unwrap().check_limits(huge, huge, &l).unwrap_err();
            assert_eq!(e.code, Code::JobTooLarge);
        }
        // below `above` nothing is simplified; invalid coarse sizes fall back to the full count
        assert!(JobLimits::coarse_counts(c, c, 10, &Default::default()).is_none());
        let tiny = crate::pipeline::MultiresOptions {
            vertices: 100,
            ..Default::default()
        };
        assert!(JobLimits::coarse_counts(huge, huge, 150, &tiny).is_none());
        // Dense path below 2k + 24 vertices.
        let d = JobLimits::estimate_bytes(c, c, 40, 5);
        assert_eq!(
            d,
            8.0 * (2.0 * 3.0 * 1e4 + 5.0 * 196.0 * 7.5 + 5.0 * 1600.0 + 64.0 * 592.0)
        );
        assert!(JobLimits::estimate_bytes(big, big, usize::MAX, usize::MAX).is_finite());
    }

    #[test]
    fn unknown_fields_are_refused_at_every_level() {
        assert!(req(serde_json::json!({"colour": 1})).is_err());
        assert!(req(serde_json::json!({"options": {"kk": 3}})).is_err());
        assert!(req(serde_json::json!({"initial_map": {"vertex": [0], "x": 1}})).is_err());
        let r = req(serde_json::json!({})).unwrap();
        // Canonical form round-trips (used for the idempotency hash).
        let s = serde_json::to_string(&r).unwrap();
        assert_eq!(serde_json::from_str::<JobRequest>(&s).unwrap(), r);
    }
}
