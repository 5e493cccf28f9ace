//! The body of `POST /v1/jobs`, its validation against the stored meshes, and its conversion to
//! [`PipelineInput`]. Unknown fields are refused everywhere. Indices are 0-based and refer to the
//! *cleaned* meshes (the vertex and face counts reported by `GET /v1/meshes/{id}`).

use super::errors::{ApiError, Code};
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

/// Vertex and face counts of a stored (cleaned) mesh.
#[derive(Clone, Copy, Debug)]
pub struct Counts {
    pub vertices: usize,
    pub faces: usize,
}

fn bad(code: Code, msg: String) -> ApiError {
    ApiError::new(code, msg)
}

fn check_ids(ids: &[u32], bound: usize, what: &str, of: &str, code: Code) -> Result<(), ApiError> {
    if let Some((i, &v)) = ids.iter().enumerate().find(|(_, v)| **v as usize >= bound) {
        return Err(bad(
            code,
            format!("{what}[{i}] = {v} is out of range: the {of} has {bound}"),
        ));
    }
    Ok(())
}

impl JobRequest {
    pub fn options(&self) -> PipelineOptions {
        self.options.clone().unwrap_or_default()
    }

    /// Check sizes and ranges against the meshes.
    pub fn validate(&self, s: Counts, t: Counts) -> Result<(), ApiError> {
        let o = self.options();
        let kmax = s.vertices.min(t.vertices);
        if o.k < 2 || o.k > kmax {
            return Err(bad(
                Code::InvalidOptions,
                format!(
                    "options.k = {} must be in [2, {kmax}] (the smaller vertex count)",
                    o.k
                ),
            ));
        }
        if o.fields == 0 {
            return Err(bad(
                Code::InvalidOptions,
                "options.fields must be >= 1".into(),
            ));
        }
        if !(o.eps.is_finite() && o.eps > 0.0) {
            return Err(bad(
                Code::InvalidOptions,
                format!("options.eps = {} must be > 0", o.eps),
            ));
        }
        match &self.initial_map {
            None => {}
            Some(InitialMapJson::Vertex(m)) => {
                if m.vertex.len() != s.vertices {
                    return Err(bad(
                        Code::InvalidInitialMap,
                        format!(
                            "initial_map.vertex has {} entries but the source has {} vertices",
                            m.vertex.len(),
                            s.vertices
                        ),
                    ));
                }
                check_ids(
                    &m.vertex,
                    t.vertices,
                    "initial_map.vertex",
                    "target vertices: target",
                    Code::InvalidInitialMap,
                )?;
            }
            Some(InitialMapJson::Points(p)) => {
                if p.face.len() != s.vertices || p.bary.len() != s.vertices {
                    return Err(bad(
                        Code::InvalidInitialMap,
                        format!(
                            "initial_map.face has {} and initial_map.bary {} entries but the source has {} vertices",
                            p.face.len(),
                            p.bary.len(),
                            s.vertices
                        ),
                    ));
                }
                check_ids(
                    &p.face,
                    t.faces,
                    "initial_map.face",
                    "target faces: target",
                    Code::InvalidInitialMap,
                )?;
                for (i, b) in p.bary.iter().enumerate() {
                    let sum: f64 = b.iter().sum();
                    if b.iter().any(|x| !x.is_finite() || *x < -1e-9) || (sum - 1.0).abs() > 1e-6 {
                        return Err(bad(
                            Code::InvalidInitialMap,
                            format!(
                                "initial_map.bary[{i}] = {b:?} is not a barycentric triple (>= 0, sum 1)"
                            ),
                        ));
                    }
                }
            }
        }
        if let Some(c) = &self.functional_map {
            if c.len() != o.k || c.iter().any(|r| r.len() != o.k) {
                return Err(bad(
                    Code::InvalidFunctionalMap,
                    format!(
                        "functional_map must be {k} x {k} (options.k); got {} rows",
                        c.len(),
                        k = o.k
                    ),
                ));
            }
            if c.iter().flatten().any(|x| !x.is_finite()) {
                return Err(bad(
                    Code::InvalidFunctionalMap,
                    "functional_map has a non-finite entry".into(),
                ));
            }
        }
        if let Some(y) = &self.y_basis {
            let p = y.first().map_or(0, |r| r.len());
            if y.len() != o.k || p == 0 {
                return Err(bad(
                    Code::InvalidYBasis,
                    format!(
                        "y_basis must have k = {} rows (options.k) of p >= 1 entries; got {} rows of {p}",
                        o.k,
                        y.len()
                    ),
                ));
            }
            if let Some((i, r)) = y.iter().enumerate().find(|(_, r)| r.len() != p) {
                return Err(bad(
                    Code::InvalidYBasis,
                    format!(
                        "y_basis[{i}] has {} entries but y_basis[0] has {p}",
                        r.len()
                    ),
                ));
            }
            for (i, r) in y.iter().enumerate() {
                if let Some(j) = r.iter().position(|x| !x.is_finite()) {
                    return Err(bad(
                        Code::InvalidYBasis,
                        format!("y_basis[{i}][{j}] is not finite"),
                    ));
                }
            }
        }
        match &self.ground_truth {
            None | Some(GroundTruthJson::Named(_)) => {
                if matches!(self.ground_truth, Some(GroundTruthJson::Named(_)))
                    && s.vertices != t.vertices
                {
                    return Err(bad(
                        Code::InvalidGroundTruth,
                        format!(
                            "ground_truth \"identity\" needs equal vertex counts (source {}, target {})",
                            s.vertices, t.vertices
                        ),
                    ));
                }
            }
            Some(GroundTruthJson::Vertex(m)) => {
                if m.vertex.len() != s.vertices {
                    return Err(bad(
                        Code::InvalidGroundTruth,
                        format!(
                            "ground_truth.vertex has {} entries but the source has {} vertices",
                            m.vertex.len(),
                            s.vertices
                        ),
                    ));
                }
                check_ids(
                    &m.vertex,
                    t.vertices,
                    "ground_truth.vertex",
                    "target vertices: target",
                    Code::InvalidGroundTruth,
                )?;
            }
            Some(GroundTruthJson::Pairs(p)) => {
                if p.source.len() != p.target.len()
                    || p.target_sym
                        .as_ref()
                        .is_some_and(|s| s.len() != p.target.len())
                {
                    return Err(bad(
                        Code::InvalidGroundTruth,
                        "ground_truth.source, target (and target_sym) must have equal lengths"
                            .into(),
                    ));
                }
                check_ids(
                    &p.source,
                    s.vertices,
                    "ground_truth.source",
                    "source vertices: source",
                    Code::InvalidGroundTruth,
                )?;
                check_ids(
                    &p.target,
                    t.vertices,
                    "ground_truth.target",
                    "target vertices: target",
                    Code::InvalidGroundTruth,
                )?;
                if let Some(ts) = &p.target_sym {
                    check_ids(
                        ts,
                        t.vertices,
                        "ground_truth.target_sym",
                        "target vertices: target",
                        Code::InvalidGroundTruth,
                    )?;
                }
            }
        }
        Ok(())
    }

    /// The pipeline input for the loaded (cleaned) meshes.
    pub fn to_input(&self, source: Arc<Mesh>, target: Arc<Mesh>) -> PipelineInput {
        let initial_map = self.initial_map.as_ref().map(|m| match m {
            InitialMapJson::Vertex(v) => InitialMap::Vertex {
                vertex: v.vertex.clone(),
            },
            InitialMapJson::Points(p) => InitialMap::Points {
                face: p.face.clone(),
                bary: p.bary.clone(),
            },
        });
        let rows = |c: &Vec<Vec<f64>>| {
            let (r, k) = (c.len(), c.first().map_or(0, |x| x.len()));
            faer::Mat::from_fn(r, k, |i, j| c[i][j])
        };
        let functional_map = self.functional_map.as_ref().map(rows);
        let y_basis = self.y_basis.as_ref().map(rows);
        let ground_truth = self.ground_truth.as_ref().map(|g| match g {
            GroundTruthJson::Named(GroundTruthName::Identity) => GroundTruth::Identity,
            GroundTruthJson::Vertex(v) => GroundTruth::VertexMap(v.vertex.clone()),
            GroundTruthJson::Pairs(p) => GroundTruth::Pairs {
                source: p.source.clone(),
                target: p.target.clone(),
                target_sym: p.target_sym.clone(),
            },
        });
        PipelineInput {
            source,
            target,
            initial_map,
            functional_map,
            y_basis,
            ground_truth,
            options: self.options(),
        }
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
            (serde_json::json!([[1.0], [0.0]]), "got 2 rows"),
            (serde_json::json!([[], [], []]), "of 0"),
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
        let input = r.to_input(m.clone(), m);
        let y = input.y_basis.unwrap();
        assert_eq!((y.nrows(), y.ncols()), (3, 2));
        assert_eq!(y[(2, 1)], 6.0);
        assert_eq!(y[(1, 0)], 3.0);
        // The options-only view of a stored request ignores the maps.
        let stored = serde_json::to_string(&r).unwrap();
        let o: StoredOptions = serde_json::from_str(&stored).unwrap();
        assert_eq!(o.options.unwrap().k, 3);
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
