//! The map vocabulary (DESIGN.md §1), shared by metrics, formats, pipeline, eval and service.
//!
//! Direction everywhere: a map goes **from the source N to the target M**, `T : N -> M`, one
//! image per source vertex; indices are 0-based.
//! - [`SurfacePoint`]: a point on M (a face and barycentric weights); defined in [`crate::mesh`].
//! - [`VertexMap`]: one target vertex per source vertex (the one-hot case of a surface map).
//! - [`InitialMap`]: T0 as given by a user, vertex ids or surface points.
//! - [`GroundTruth`]: the reference correspondence of the error metrics.
//! - [`FmapTargetToSource`]: the functional map `C_T = Phi_N^+ P_T Phi_M` (k_N x k_M), which
//!   takes coefficients on M to coefficients on N (the pull-back of `T`).
//! - [`MapOutput`]: a surface map with the nearest vertex of every point, as written in JSON.

use crate::mesh::Mesh;
pub use crate::mesh::SurfacePoint;
use serde::{Deserialize, Serialize};

/// A vertex-to-vertex map `N -> M`: entry `i` is the target vertex of source vertex `i`.
/// Serialised as a plain JSON array.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct VertexMap(pub Vec<u32>);

/// Why a vertex map has no surface-point form: the first source vertex at fault.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum VertexMapError {
    #[error("source vertex {index}: target vertex {vertex} out of range")]
    OutOfRange { index: usize, vertex: u32 },
    #[error("source vertex {index}: target vertex {vertex} is in no face")]
    NoFace { index: usize, vertex: u32 },
}

impl VertexMap {
    /// Every image as a one-hot surface point on the first face (in face order) holding it.
    pub fn to_points(&self, target: &Mesh) -> Result<Vec<SurfacePoint>, VertexMapError> {
        vertex_map_points(target, &self.0)
    }
}

/// One-hot surface points of a vertex map (`vertex[i]` is the target vertex of source vertex
/// i), each on the first face (in face order) that holds its vertex.
pub fn vertex_map_points(
    target: &Mesh,
    vertex: &[u32],
) -> Result<Vec<SurfacePoint>, VertexMapError> {
    let mut first_face = vec![u32::MAX; target.n_vertices()];
    for (f, t) in target.faces.iter().enumerate() {
        for &v in t {
            if let Some(slot) = first_face.get_mut(v as usize)
                && *slot == u32::MAX
            {
                *slot = f as u32;
            }
        }
    }
    vertex
        .iter()
        .enumerate()
        .map(|(index, &v)| {
            let face = *first_face
                .get(v as usize)
                .ok_or(VertexMapError::OutOfRange { index, vertex: v })?;
            if face == u32::MAX {
                return Err(VertexMapError::NoFace { index, vertex: v });
            }
            let tri = target.faces[face as usize];
            let mut bary = [0.0; 3];
            for c in 0..3 {
                if tri[c] == v {
                    bary[c] = 1.0;
                    break;
                }
            }
            Ok(SurfacePoint { face, bary })
        })
        .collect()
}

impl std::ops::Deref for VertexMap {
    type Target = [u32];
    fn deref(&self) -> &[u32] {
        &self.0
    }
}

impl From<Vec<u32>> for VertexMap {
    fn from(v: Vec<u32>) -> Self {
        VertexMap(v)
    }
}

/// The initial continuous map T0 : source -> target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum InitialMap {
    /// One surface point on the target per source vertex. Listed first so that JSON carrying
    /// both forms (what `flowmatch bim` and `match` write) keeps its surface points.
    Points { face: Vec<u32>, bary: Vec<[f64; 3]> },
    /// One 0-based target vertex per source vertex.
    Vertex { vertex: Vec<u32> },
}

impl InitialMap {
    /// T0 given as surface points.
    pub fn from_points(points: &[SurfacePoint]) -> InitialMap {
        InitialMap::Points {
            face: points.iter().map(|p| p.face).collect(),
            bary: points.iter().map(|p| p.bary).collect(),
        }
    }

    /// Number of source vertices the map covers (the shorter list of a malformed `Points`).
    pub fn len(&self) -> usize {
        match self {
            InitialMap::Points { face, bary } => face.len().min(bary.len()),
            InitialMap::Vertex { vertex } => vertex.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// T0 as surface points on the target. Barycentric weights are clamped at 0 and
    /// renormalised; a vertex id becomes the point at that vertex of its first incident face
    /// (`vertex_faces` as in [`crate::mesh::Topology`]). `Err(i)` names the first source vertex
    /// whose target vertex lies in no face. Ranges are checked by the pipeline's validation.
    pub fn to_points(
        &self,
        target: &Mesh,
        vertex_faces: &[Vec<u32>],
    ) -> Result<Vec<SurfacePoint>, usize> {
        match self {
            InitialMap::Vertex { vertex } => vertex
                .iter()
                .enumerate()
                .map(|(i, &v)| SurfacePoint::at_vertex(target, vertex_faces, v).ok_or(i))
                .collect(),
            InitialMap::Points { face, bary } => Ok(face
                .iter()
                .zip(bary)
                .map(|(&f, b)| {
                    let c = [b[0].max(0.0), b[1].max(0.0), b[2].max(0.0)];
                    let s = c[0] + c[1] + c[2];
                    SurfacePoint {
                        face: f,
                        bary: [c[0] / s, c[1] / s, c[2] / s],
                    }
                })
                .collect()),
        }
    }
}

/// Ground truth for the error metrics (all indices 0-based).
#[derive(Clone, Debug, PartialEq)]
pub enum GroundTruth {
    /// Source vertex i corresponds to target vertex i (same connectivity, e.g. SCAPE).
    Identity,
    /// One target vertex per source vertex.
    VertexMap(Vec<u32>),
    /// Sparse correspondences: `source[j]` corresponds to `target[j]`; `target_sym[j]` is the
    /// left-right mirror of `target[j]` when given.
    Pairs {
        source: Vec<u32>,
        target: Vec<u32>,
        target_sym: Option<Vec<u32>>,
    },
}

/// The functional map of `T : N -> M`, `C_T = Phi_N^+ P_T Phi_M` (k_N x k_M): it takes
/// coefficients of a function on the target M to the coefficients of its pull-back `f o T` on
/// the source N (DESIGN.md §1). Composition is multiplication: `C_{phi o T} = C_T C_phi`.
#[derive(Clone, Debug, PartialEq)]
pub struct FmapTargetToSource(pub faer::Mat<f64>);

impl FmapTargetToSource {
    /// k_N, the source basis size (rows).
    pub fn k_source(&self) -> usize {
        self.0.nrows()
    }
    /// k_M, the target basis size (columns).
    pub fn k_target(&self) -> usize {
        self.0.ncols()
    }
    pub fn as_mat(&self) -> &faer::Mat<f64> {
        &self.0
    }
    pub fn as_ref(&self) -> faer::MatRef<'_, f64> {
        self.0.as_ref()
    }
    pub fn into_mat(self) -> faer::Mat<f64> {
        self.0
    }
}

/// A surface map as written in JSON: surface points plus the nearest vertex of each.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct MapOutput {
    pub face: Vec<u32>,
    pub bary: Vec<[f64; 3]>,
    /// Nearest vertex of each point.
    pub vertex: Vec<u32>,
}

impl MapOutput {
    pub fn from_points(target: &Mesh, points: &[SurfacePoint]) -> MapOutput {
        MapOutput {
            face: points.iter().map(|p| p.face).collect(),
            bary: points.iter().map(|p| p.bary).collect(),
            vertex: points.iter().map(|p| p.nearest_vertex(target)).collect(),
        }
    }

    /// The surface points (`face`, `bary`), the inverse of [`MapOutput::from_points`].
    pub fn points(&self) -> Vec<SurfacePoint> {
        self.face
            .iter()
            .zip(&self.bary)
            .map(|(&face, &bary)| SurfacePoint { face, bary })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{Topology, generate};

    #[test]
    fn vertex_maps_become_one_hot_points_at_the_same_vertex() {
        let m = generate::icosphere(1);
        let vm = VertexMap((0..m.n_vertices() as u32).rev().collect());
        let pts = vm.to_points(&m).unwrap();
        for (p, &v) in pts.iter().zip(vm.iter()) {
            assert_eq!(p.nearest_vertex(&m), v);
            assert_eq!(p.bary.iter().filter(|&&b| b == 1.0).count(), 1);
        }
        assert_eq!(
            VertexMap(vec![0, 9999]).to_points(&m),
            Err(VertexMapError::OutOfRange {
                index: 1,
                vertex: 9999
            })
        );
        assert_eq!(
            serde_json::to_string(&VertexMap(vec![3, 1])).unwrap(),
            "[3,1]"
        );
    }

    #[test]
    fn initial_maps_convert_to_points_and_back() {
        let m = generate::icosphere(1);
        let vf = Topology::new(&m).vertex_faces;
        let init = InitialMap::Vertex {
            vertex: vec![5, 0, 7],
        };
        let pts = init.to_points(&m, &vf).unwrap();
        let back: Vec<u32> = pts.iter().map(|p| p.nearest_vertex(&m)).collect();
        assert_eq!(back, [5, 0, 7]);
        let as_points = InitialMap::from_points(&pts);
        assert_eq!(as_points.len(), 3);
        assert_eq!(as_points.to_points(&m, &vf).unwrap(), pts);
        // Negative round-off is clamped and the weights renormalised.
        let p = InitialMap::Points {
            face: vec![0],
            bary: vec![[-1e-13, 0.5, 0.5]],
        };
        assert_eq!(p.to_points(&m, &vf).unwrap()[0].bary, [0.0, 0.5, 0.5]);
        let out = MapOutput::from_points(&m, &pts);
        assert_eq!(out.vertex, [5, 0, 7]);
        assert_eq!(out.points(), pts);
    }
}
