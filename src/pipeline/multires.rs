//! Coarse-to-fine matching of large meshes (issue 15, item 3): a mesh with more than
//! `above` vertices is simplified to about `vertices` (`mesh::simplify`, quadric edge
//! collapse; the coarse vertices are a subset of the fine ones), the stages run on the coarse
//! pair, and every map is lifted back to every fine source vertex:
//!
//! ```text
//! p (fine source vertex)  ->  s(p) = closest point of the coarse source, in face (c0, c1, c2)
//!                              with weights b
//! y(p) = sum_i b_i X(T_coarse(c_i))     (a point of R^3 near the coarse target)
//! T(p) = closest point of the fine target to y(p)
//! ```
//! Interpolating inside a coarse face is continuous and so is the closest-point projection
//! away from the medial axis, so a continuous coarse map lifts to a continuous map. The
//! metrics are computed on the input meshes with the input's ground truth, as for any job.
//!
//! What is not lifted: the functional map report, the vector field and the objective describe
//! the coarse pair (its bases and fields); `metrics.flow.untangle` counts coarse faces. The
//! ground truth the coarse stages see (only for the candidates' diagnostic `gt_chord_error`)
//! is the input's moved to nearest coarse vertices.
//!
//! Skipped (full resolution, with a warning) when the job gives a functional map, Y_p or a
//! model (they live in the full-resolution bases), or when simplification would change a
//! mesh's topology.

use super::stages::Recorder;
use super::{GroundTruth, PipelineError, PipelineInput, StageMaps};
use crate::correspondence::InitialMap;
use crate::mesh::closest::SurfaceIndex;
use crate::mesh::simplify::simplify_to;
use crate::mesh::validate::{ValidationOptions, validate_and_clean};
use crate::mesh::{Mesh, SurfacePoint, Topology};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Instant;

/// Job option `multiresolution`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultiresOptions {
    /// Use the coarse-to-fine path for meshes above `above` vertices.
    pub enabled: bool,
    /// A mesh with more vertices than this is simplified.
    pub above: usize,
    /// Vertex count of a simplified mesh (at least 1000 and 4 k).
    pub vertices: usize,
}

impl Default for MultiresOptions {
    fn default() -> Self {
        MultiresOptions {
            enabled: true,
            above: 20_000,
            vertices: 12_500,
        }
    }
}

impl MultiresOptions {
    /// The smallest accepted `vertices` for basis size `k`.
    pub fn min_vertices(&self, k: usize) -> usize {
        1000.max(4 * k)
    }
}

/// `multiresolution` of a job's result: the vertex counts the stages ran on.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MultiresReport {
    pub source_vertices: usize,
    pub target_vertices: usize,
    pub source_simplified: bool,
    pub target_simplified: bool,
}

/// One mesh's coarse copy.
struct Level {
    coarse: Arc<Mesh>,
    /// Fine id of each coarse vertex.
    fine_vertex: Vec<u32>,
    simplified: bool,
}

/// The coarse pair of a multiresolution job.
pub struct Plan {
    source: Level,
    target: Level,
}

/// The coarse copies `input` needs, or `None` for a full-resolution run (with a warning in
/// `rec` when the path was skipped).
pub fn plan(input: &PipelineInput, rec: &mut Recorder<'_>) -> Result<Option<Plan>, PipelineError> {
    let o = &input.options.multiresolution;
    let large = |m: &Mesh| m.n_vertices() > o.above;
    if !o.enabled || !(large(&input.source) || large(&input.target)) {
        return Ok(None);
    }
    if input.functional_map.is_some() || input.y_basis.is_some() || input.model.is_some() {
        rec.warnings.push(
            "multiresolution skipped: the given functional map, y_basis or model lives in the \
             full-resolution bases"
                .into(),
        );
        return Ok(None);
    }
    let t = Instant::now();
    let level = |m: &Arc<Mesh>, which: &str| -> Result<Result<Level, String>, PipelineError> {
        if !large(m) {
            return Ok(Ok(Level {
                coarse: m.clone(),
                fine_vertex: (0..m.n_vertices() as u32).collect(),
                simplified: false,
            }));
        }
        let report = validate_and_clean(m, &ValidationOptions::default())
            .map_err(|e| PipelineError::InvalidInput(format!("{which}: {e}")))?
            .report;
        Ok(simplify_to(m, &report, o.vertices)
            .map(|s| Level {
                coarse: Arc::new(s.mesh),
                fine_vertex: s.fine_vertex,
                simplified: true,
            })
            .map_err(|e| format!("{which}: {e}")))
    };
    let (source, target) = (
        level(&input.source, "source")?,
        level(&input.target, "target")?,
    );
    rec.time("simplify", t);
    match (source, target) {
        (Ok(source), Ok(target)) => Ok(Some(Plan { source, target })),
        (Err(e), _) | (_, Err(e)) => {
            rec.warnings
                .push(format!("multiresolution skipped (full resolution): {e}"));
            Ok(None)
        }
    }
}

/// Nearest vertex of `mesh` (through `index`) to `p`.
fn nearest_vertex(index: &SurfaceIndex<'_>, mesh: &Mesh, p: [f64; 3]) -> Option<u32> {
    index.closest(p).map(|(sp, _)| sp.nearest_vertex(mesh))
}

impl Plan {
    pub fn report(&self) -> MultiresReport {
        MultiresReport {
            source_vertices: self.source.coarse.n_vertices(),
            target_vertices: self.target.coarse.n_vertices(),
            source_simplified: self.source.simplified,
            target_simplified: self.target.simplified,
        }
    }

    /// The job on the coarse pair: T0 and the ground truth moved to it (module doc).
    pub fn coarse_input(
        &self,
        input: &PipelineInput,
        rec: &mut Recorder<'_>,
    ) -> Result<PipelineInput, PipelineError> {
        let t = Instant::now();
        let (fine_t, coarse_t) = (&*input.target, &*self.target.coarse);
        let coarse_t_index = SurfaceIndex::new(coarse_t);
        let initial_map = match &input.initial_map {
            None => None,
            Some(init) => {
                let topo = Topology::new(fine_t);
                let fine_pts = init.to_points(fine_t, &topo.vertex_faces).map_err(|i| {
                    PipelineError::InvalidInput(format!(
                        "initial_map: source vertex {i} maps to a target vertex in no face"
                    ))
                })?;
                let pts: Option<Vec<SurfacePoint>> = self
                    .source
                    .fine_vertex
                    .par_iter()
                    .map(|&v| {
                        let y = fine_pts[v as usize].position(fine_t);
                        coarse_t_index.closest(y).map(|(sp, _)| sp)
                    })
                    .collect();
                let pts = pts.ok_or_else(|| {
                    PipelineError::numerical("multiresolution", "coarse target has no faces")
                })?;
                Some(InitialMap::from_points(&pts))
            }
        };
        let ground_truth = input
            .ground_truth
            .as_ref()
            .map(|gt| self.coarse_ground_truth(gt, fine_t, &coarse_t_index, input));
        let mut options = input.options.clone();
        options.multiresolution.enabled = false;
        rec.time("multiresolution_transfer", t);
        Ok(PipelineInput {
            source: self.source.coarse.clone(),
            target: self.target.coarse.clone(),
            initial_map,
            functional_map: None,
            y_basis: None,
            model: None,
            ground_truth,
            options,
        })
    }

    /// The input's ground truth on the coarse pair, every correspondence moved to the nearest
    /// coarse vertices (diagnostics of the coarse stages only; module doc).
    fn coarse_ground_truth(
        &self,
        gt: &GroundTruth,
        fine_t: &Mesh,
        coarse_t_index: &SurfaceIndex<'_>,
        input: &PipelineInput,
    ) -> GroundTruth {
        let coarse_t = &*self.target.coarse;
        let to_coarse_t = |v: u32| {
            fine_t
                .vertices
                .get(v as usize)
                .and_then(|&p| nearest_vertex(coarse_t_index, coarse_t, p))
        };
        let (mut source, mut target) = (Vec::new(), Vec::new());
        match gt {
            GroundTruth::Identity | GroundTruth::VertexMap(_) => {
                for (i, &v) in self.source.fine_vertex.iter().enumerate() {
                    let t = match gt {
                        GroundTruth::VertexMap(m) => m.get(v as usize).copied(),
                        _ => Some(v),
                    };
                    if let Some(c) = t.and_then(to_coarse_t) {
                        source.push(i as u32);
                        target.push(c);
                    }
                }
            }
            GroundTruth::Pairs {
                source: s,
                target: t,
                ..
            } => {
                let coarse_s = &*self.source.coarse;
                let coarse_s_index = SurfaceIndex::new(coarse_s);
                for (&a, &b) in s.iter().zip(t) {
                    let cs = input
                        .source
                        .vertices
                        .get(a as usize)
                        .and_then(|&p| nearest_vertex(&coarse_s_index, coarse_s, p));
                    if let (Some(cs), Some(ct)) = (cs, to_coarse_t(b)) {
                        source.push(cs);
                        target.push(ct);
                    }
                }
            }
        }
        GroundTruth::Pairs {
            source,
            target,
            target_sym: None,
        }
    }

    /// Every map of `maps` (on the coarse pair) lifted to the input's meshes (module doc).
    pub(crate) fn lift(
        &self,
        input: &PipelineInput,
        maps: StageMaps,
        rec: &mut Recorder<'_>,
    ) -> Result<StageMaps, PipelineError> {
        let t = Instant::now();
        let (fine_s, fine_t) = (&*input.source, &*input.target);
        let (coarse_s, coarse_t) = (&*self.source.coarse, &*self.target.coarse);
        let coarse_s_index = SurfaceIndex::new(coarse_s);
        let fine_t_index = SurfaceIndex::new(fine_t);
        let no_faces = || PipelineError::numerical("multiresolution", "a mesh has no faces");
        // Each fine source vertex on the coarse source.
        let on_coarse: Option<Vec<SurfacePoint>> = fine_s
            .vertices
            .par_iter()
            .map(|&p| coarse_s_index.closest(p).map(|(sp, _)| sp))
            .collect();
        let on_coarse = on_coarse.ok_or_else(no_faces)?;
        let lift_points =
            |coarse_map: &[SurfacePoint]| -> Result<Vec<SurfacePoint>, PipelineError> {
                let image: Vec<[f64; 3]> =
                    coarse_map.iter().map(|q| q.position(coarse_t)).collect();
                let pts: Option<Vec<SurfacePoint>> = on_coarse
                    .par_iter()
                    .map(|s| {
                        let f = coarse_s.faces[s.face as usize];
                        let mut y = [0.0; 3];
                        for c in 0..3 {
                            let x = image[f[c] as usize];
                            for d in 0..3 {
                                y[d] += s.bary[c] * x[d];
                            }
                        }
                        fine_t_index.closest(y).map(|(sp, _)| sp)
                    })
                    .collect();
                pts.ok_or_else(no_faces)
            };
        let topo_c = Topology::new(coarse_t);
        let nn_points: Option<Vec<SurfacePoint>> = maps
            .nn
            .iter()
            .map(|&v| SurfacePoint::at_vertex(coarse_t, &topo_c.vertex_faces, v))
            .collect();
        let nn_points = nn_points.ok_or_else(no_faces)?;
        let nn = lift_points(&nn_points)?
            .iter()
            .map(|p| p.nearest_vertex(fine_t))
            .collect();
        let lifted = StageMaps {
            t0: lift_points(&maps.t0)?,
            flowed: lift_points(&maps.flowed)?,
            refined: match &maps.refined {
                Some(r) => Some(lift_points(r)?),
                None => None,
            },
            nn,
            ..maps
        };
        rec.time("multiresolution_lift", t);
        Ok(lifted)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cancel::CancelToken;
    use crate::mesh::generate::{ellipsoid, subdivide_midpoint};
    use crate::pipeline::{DirectBasis, PipelineOptions, run};

    #[test]
    fn large_meshes_run_coarse_and_every_map_covers_the_fine_vertices() {
        // 2562 vertices, above the lowered threshold: both sides simplified to ~1000.
        let fine = subdivide_midpoint(&ellipsoid(3, [1.0, 0.8, 0.6]));
        let n = fine.n_vertices();
        let mut options = PipelineOptions {
            k: 30,
            fields: 10,
            ..Default::default()
        };
        options.refine.enabled = false;
        options.multiresolution = MultiresOptions {
            enabled: true,
            above: 2000,
            vertices: 1000,
        };
        let input = PipelineInput {
            source: Arc::new(fine.clone()),
            target: Arc::new(fine.clone()),
            initial_map: Some(InitialMap::Vertex {
                vertex: (0..n as u32).collect(),
            }),
            functional_map: None,
            y_basis: None,
            model: None,
            ground_truth: Some(GroundTruth::Identity),
            options,
        };
        let res = run(&input, &DirectBasis, &|_, _| {}, &CancelToken::never()).expect("job");
        let mr = res
            .multiresolution
            .as_ref()
            .unwrap_or_else(|| panic!("multiresolution did not run: {:?}", res.warnings));
        assert!(mr.source_simplified && mr.target_simplified);
        assert!(mr.source_vertices < 1300 && mr.target_vertices < 1300);
        assert_eq!(res.map.face.len(), n);
        assert_eq!(res.initial_map.face.len(), n);
        assert_eq!(res.baseline.nn.vertex.len(), n);
        // The identity T0 lifted through the coarse pair stays within a coarse edge of the
        // identity: the lifting error is the simplification's, not a mismatch.
        let t0_err = res
            .metrics
            .initial
            .as_ref()
            .and_then(|m| m.geodesic_error.as_ref())
            .expect("errors")
            .direct
            .mean;
        assert!(t0_err < 0.02, "lifted identity T0 error {t0_err}");
        assert!(res.timings_s.seconds.contains_key("multiresolution_lift"));
    }

    #[test]
    fn a_given_functional_map_keeps_the_full_resolution() {
        let fine = subdivide_midpoint(&ellipsoid(3, [1.0, 0.8, 0.6]));
        let mut options = PipelineOptions {
            k: 20,
            fields: 5,
            ..Default::default()
        };
        options.refine.enabled = false;
        options.metrics = false;
        options.multiresolution.above = 900;
        options.multiresolution.vertices = 1000;
        let input = PipelineInput {
            source: Arc::new(fine.clone()),
            target: Arc::new(fine.clone()),
            initial_map: Some(InitialMap::Vertex {
                vertex: (0..fine.n_vertices() as u32).collect(),
            }),
            functional_map: Some(faer::Mat::identity(20, 20)),
            y_basis: None,
            model: None,
            ground_truth: None,
            options,
        };
        // above < vertices is refused by validation
        let err = run(&input, &DirectBasis, &|_, _| {}, &CancelToken::never());
        assert!(
            matches!(err, Err(PipelineError::InvalidInput(m)) if m.contains("multiresolution"))
        );
        let mut input = input;
        input.options.multiresolution.above = 2000;
        let res = run(&input, &DirectBasis, &|_, _| {}, &CancelToken::never()).expect("job");
        assert!(res.multiresolution.is_none());
        assert!(
            res.warnings
                .iter()
                .any(|w| w.contains("multiresolution skipped"))
        );
    }
}
