//! The per-shape precomputation of BIM ([`Shape`]): pinched vertices split, the genus-0 check,
//! edge-graph geodesics, AGD and its maxima (the feature points), the mid-edge flattening and its
//! point locator.

use super::geodesic::EdgeGraph;
use super::{BimError, BimOptions, flatten, locate, sampling};
use crate::cancel::CancelToken;
use crate::mesh::{Mesh, Topology};
use rayon::prelude::*;

/// Everything BIM precomputes on one shape.
pub struct Shape {
    pub mesh: Mesh,
    pub topo: Topology,
    pub graph: EdgeGraph,
    pub area: f64,
    pub face_areas: Vec<f64>,
    pub face_normals: Vec<[f64; 3]>,
    pub agd: Vec<f64>,
    pub features: Vec<usize>,
    /// Geodesic distances between features and their AGD, in units of √Area.
    pub feature_dist: Vec<Vec<f64>>,
    pub feature_agd: Vec<f64>,
    pub flat: flatten::Flattening,
    pub locator: locate::Locator,
    /// Pinched vertices split (copies appended after the input's vertices).
    pub split_vertices: usize,
}

/// Split every non-manifold ("pinched") vertex, whose incident faces form several edge-connected
/// fans, into one vertex per fan; the copies are appended after the original vertices, face ids
/// are unchanged (so surface points stay valid on the original mesh). SCAPE meshes have one such
/// vertex (Euler characteristic 1 although closed and edge-manifold).
pub fn split_pinched_vertices(mesh: &Mesh, topo: &Topology) -> (Mesh, usize) {
    let mut out = mesh.clone();
    let mut splits = 0;
    for v in 0..mesh.n_vertices() {
        let faces = &topo.vertex_faces[v];
        if faces.len() < 2 {
            continue;
        }
        // label fans by flood fill across the edges incident to v
        let mut label = vec![usize::MAX; faces.len()];
        let mut fans = 0;
        for start in 0..faces.len() {
            if label[start] != usize::MAX {
                continue;
            }
            let mut stack = vec![start];
            label[start] = fans;
            while let Some(k) = stack.pop() {
                let f = faces[k] as usize;
                let Some(c) = mesh.faces[f].iter().position(|&u| u as usize == v) else {
                    continue;
                };
                for e in [(c + 1) % 3, (c + 2) % 3] {
                    if let Some(g) = topo.neighbour(f, e)
                        && let Some(kg) = faces.iter().position(|&h| h == g)
                        && label[kg] == usize::MAX
                    {
                        label[kg] = fans;
                        stack.push(kg);
                    }
                }
            }
            fans += 1;
        }
        for fan in 1..fans {
            let nv = out.vertices.len() as u32;
            out.vertices.push(mesh.vertices[v]);
            for (k, &f) in faces.iter().enumerate() {
                if label[k] == fan {
                    for u in out.faces[f as usize].iter_mut() {
                        if *u as usize == v {
                            *u = nv;
                        }
                    }
                }
            }
            splits += 1;
        }
    }
    (out, splits)
}

/// Check that `mesh` is closed, edge-manifold and of Euler characteristic 2.
pub fn check_genus_zero(mesh: &Mesh, topo: &Topology, which: &'static str) -> Result<(), BimError> {
    let err = |reason: String| BimError::NotGenusZero {
        mesh: which,
        reason,
    };
    if mesh.n_faces() < 4 {
        return Err(err(format!("only {} faces", mesh.n_faces())));
    }
    if let Some(e) = (0..topo.n_edges()).find(|&e| topo.is_boundary_edge(e)) {
        let [i, j] = topo.edges[e];
        return Err(err(format!(
            "edge ({i}, {j}) is on a boundary (the surface is not closed)"
        )));
    }
    let chi = mesh.n_vertices() as i64 - topo.n_edges() as i64 + mesh.n_faces() as i64;
    if chi != 2 {
        return Err(err(format!(
            "Euler characteristic {chi} (genus {} if connected), expected 2",
            (2 - chi) / 2
        )));
    }
    Ok(())
}

impl Shape {
    /// Precompute everything for one shape.
    pub fn new(
        input: &Mesh,
        opts: &BimOptions,
        which: &'static str,
        cancel: &CancelToken,
    ) -> Result<Shape, BimError> {
        let topo0 = Topology::new(input);
        let (split, n_split) = split_pinched_vertices(input, &topo0);
        let (mesh, topo) = if n_split > 0 {
            let t = Topology::new(&split);
            (&split, t)
        } else {
            (input, topo0)
        };
        check_genus_zero(mesh, &topo, which)?;
        let graph = EdgeGraph::new(mesh);
        let area = mesh.area();
        let agd = sampling::average_geodesic_distance(&graph, opts.agd_samples, cancel)?;
        if agd.iter().any(|d| !d.is_finite()) {
            return Err(BimError::NotGenusZero {
                mesh: which,
                reason: "the mesh is not connected".into(),
            });
        }
        let features = sampling::agd_maxima(
            &graph,
            &agd,
            opts.feature_radius * area.sqrt(),
            opts.max_features,
        );
        if features.len() < 3 {
            return Err(BimError::TooFewFeatures {
                mesh: which,
                reason: format!("{} AGD maxima found, at least 3 are needed", features.len()),
            });
        }
        let cut_vertex = (0..agd.len())
            .min_by(|&a, &b| agd[a].total_cmp(&agd[b]))
            .unwrap_or(0);
        let cut_face = flatten::best_face_at(mesh, &topo, cut_vertex)
            .ok_or_else(|| BimError::Numerical(format!("vertex {cut_vertex} has no face")))?;
        let d_cut = graph.distances_from(cut_vertex);
        let far = (0..d_cut.len())
            .max_by(|&a, &b| d_cut[a].total_cmp(&d_cut[b]))
            .unwrap_or(0);
        let flat = flatten::flatten(mesh, &topo, cut_face, far)?;
        let locator = locate::Locator::new(mesh, &topo, &flat);
        let sa = area.sqrt();
        let feature_dist = features
            .par_iter()
            .map(|&f| {
                let d = graph.distances_from(f);
                features.iter().map(|&g| d[g] / sa).collect()
            })
            .collect();
        let feature_agd = features.iter().map(|&f| agd[f] / sa).collect();
        Ok(Shape {
            feature_dist,
            feature_agd,
            mesh: mesh.clone(),
            face_areas: mesh.face_areas(),
            face_normals: mesh.face_normals(),
            topo,
            graph,
            area,
            agd,
            features,
            flat,
            locator,
            split_vertices: n_split,
        })
    }
}
