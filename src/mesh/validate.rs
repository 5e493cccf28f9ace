//! Validation and cleaning of input meshes (DESIGN.md §2.1), returning a [`ValidationReport`].

use super::{Mesh, Topology};
use serde::Serialize;

/// Options of [`validate_and_clean`].
#[derive(Clone, Debug)]
pub struct ValidationOptions {
    /// A face is degenerate when its area is below `degenerate_area_rel * mean_edge_length^2`.
    pub degenerate_area_rel: f64,
}

impl Default for ValidationOptions {
    fn default() -> Self {
        ValidationOptions {
            degenerate_area_rel: 1e-12,
        }
    }
}

/// What validation found. Serialised as the JSON of `flowmatch mesh-info`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ValidationReport {
    pub vertices: usize,
    pub faces: usize,
    pub edges: usize,
    pub input_vertices: usize,
    pub input_faces: usize,
    pub removed_unreferenced_vertices: usize,
    pub removed_duplicate_faces: usize,
    pub components: usize,
    pub boundary_loops: usize,
    pub euler_characteristic: i64,
    /// Genus of a closed connected mesh; for several components or boundaries the sum over
    /// components of `(2 - chi_c - b_c) / 2`.
    pub genus: i64,
    pub area: f64,
    pub bounding_box: [[f64; 3]; 2],
    pub warnings: Vec<String>,
}

/// A validated mesh with its report and the map from input vertex ids to cleaned ids
/// (`None` for removed vertices).
#[derive(Clone, Debug)]
pub struct CleanMesh {
    pub mesh: Mesh,
    pub report: ValidationReport,
    pub old_to_new: Vec<Option<u32>>,
}

/// Why a mesh was refused. Each names the element and the reason.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ValidationError {
    #[error("mesh has no faces")]
    Empty,
    #[error("vertex {vertex} has a non-finite coordinate {value}")]
    NonFinite { vertex: usize, value: f64 },
    #[error("face {face} refers to vertex {index}, out of range (mesh has {n_vertices} vertices)")]
    IndexOutOfRange {
        face: usize,
        index: u32,
        n_vertices: usize,
    },
    #[error("face {face} is degenerate (repeated vertex or area {area:e})")]
    DegenerateFace { face: usize, area: f64 },
    #[error("edge ({a}, {b}) is non-manifold: shared by {count} faces (first faces {faces:?})")]
    NonManifoldEdge {
        a: u32,
        b: u32,
        count: usize,
        faces: Vec<usize>,
    },
    #[error("faces {face_a} and {face_b} are inconsistently oriented across edge ({a}, {b})")]
    InconsistentOrientation {
        a: u32,
        b: u32,
        face_a: usize,
        face_b: usize,
    },
}

/// Check and clean `mesh`: finite coordinates, indices in range, no degenerate faces, duplicate
/// faces removed, unreferenced vertices removed, edge-manifold, consistently oriented.
pub fn validate_and_clean(
    mesh: &Mesh,
    opts: &ValidationOptions,
) -> Result<CleanMesh, ValidationError> {
    if mesh.faces.is_empty() {
        return Err(ValidationError::Empty);
    }
    for (i, v) in mesh.vertices.iter().enumerate() {
        for &c in v {
            if !c.is_finite() {
                return Err(ValidationError::NonFinite {
                    vertex: i,
                    value: c,
                });
            }
        }
    }
    let nv = mesh.n_vertices();
    for (f, t) in mesh.faces.iter().enumerate() {
        for &i in t {
            if i as usize >= nv {
                return Err(ValidationError::IndexOutOfRange {
                    face: f,
                    index: i,
                    n_vertices: nv,
                });
            }
        }
    }
    let mut warnings = Vec::new();
    // Duplicate faces (same vertex set).
    let mut seen = std::collections::HashSet::new();
    let mut faces = Vec::with_capacity(mesh.n_faces());
    for t in &mesh.faces {
        let mut k = *t;
        k.sort_unstable();
        if seen.insert(k) {
            faces.push(*t);
        }
    }
    let removed_dup = mesh.n_faces() - faces.len();
    if removed_dup > 0 {
        warnings.push(format!("removed {removed_dup} duplicate faces"));
    }
    // Unreferenced vertices.
    let mut used = vec![false; nv];
    for t in &faces {
        for &i in t {
            used[i as usize] = true;
        }
    }
    let mut old_to_new = vec![None; nv];
    let mut vertices = Vec::new();
    for i in 0..nv {
        if used[i] {
            old_to_new[i] = Some(vertices.len() as u32);
            vertices.push(mesh.vertices[i]);
        }
    }
    let removed_unref = nv - vertices.len();
    if removed_unref > 0 {
        warnings.push(format!("removed {removed_unref} unreferenced vertices"));
    }
    for t in &mut faces {
        for i in t.iter_mut() {
            *i = old_to_new[*i as usize].unwrap_or(0);
        }
    }
    let clean = Mesh::new(vertices, faces);
    // Degenerate faces.
    let areas = clean.face_areas();
    let mut el = 0.0;
    for f in 0..clean.n_faces() {
        let [a, b, c] = clean.face_points(f);
        el += super::norm(super::sub(a, b))
            + super::norm(super::sub(b, c))
            + super::norm(super::sub(c, a));
    }
    let mean_edge = el / (3 * clean.n_faces()) as f64;
    let tol = opts.degenerate_area_rel * mean_edge * mean_edge;
    for (f, t) in clean.faces.iter().enumerate() {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] || areas[f] <= tol {
            return Err(ValidationError::DegenerateFace {
                face: f,
                area: areas[f],
            });
        }
    }
    // Manifoldness and orientation.
    let mut dir: Vec<(u32, u32, usize)> = Vec::with_capacity(3 * clean.n_faces());
    for (f, t) in clean.faces.iter().enumerate() {
        for c in 0..3 {
            dir.push((t[c], t[(c + 1) % 3], f));
        }
    }
    let mut und: Vec<(u32, u32, usize, bool)> = dir
        .iter()
        .map(|&(a, b, f)| (a.min(b), a.max(b), f, a < b))
        .collect();
    und.sort_unstable();
    let mut k = 0;
    while k < und.len() {
        let mut l = k;
        while l < und.len() && und[l].0 == und[k].0 && und[l].1 == und[k].1 {
            l += 1;
        }
        let count = l - k;
        if count > 2 {
            return Err(ValidationError::NonManifoldEdge {
                a: und[k].0,
                b: und[k].1,
                count,
                faces: und[k..l].iter().map(|x| x.2).collect(),
            });
        }
        if count == 2 && und[k].3 == und[k + 1].3 {
            return Err(ValidationError::InconsistentOrientation {
                a: und[k].0,
                b: und[k].1,
                face_a: und[k].2,
                face_b: und[k + 1].2,
            });
        }
        k = l;
    }
    let topo = Topology::new(&clean);
    let (components, boundary_loops, genus) = component_stats(&clean, &topo);
    let chi = clean.n_vertices() as i64 - topo.n_edges() as i64 + clean.n_faces() as i64;
    let (lo, hi) = clean.bounding_box().unwrap_or(([0.0; 3], [0.0; 3]));
    if components > 1 {
        warnings.push(format!("mesh has {components} connected components"));
    }
    let report = ValidationReport {
        vertices: clean.n_vertices(),
        faces: clean.n_faces(),
        edges: topo.n_edges(),
        input_vertices: mesh.n_vertices(),
        input_faces: mesh.n_faces(),
        removed_unreferenced_vertices: removed_unref,
        removed_duplicate_faces: removed_dup,
        components,
        boundary_loops,
        euler_characteristic: chi,
        genus,
        area: areas.iter().sum(),
        bounding_box: [lo, hi],
        warnings,
    };
    Ok(CleanMesh {
        mesh: clean,
        report,
        old_to_new,
    })
}

/// Connected components (through edges), boundary loops and total genus.
fn component_stats(mesh: &Mesh, topo: &Topology) -> (usize, usize, i64) {
    let nv = mesh.n_vertices();
    let mut parent: Vec<usize> = (0..nv).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for e in &topo.edges {
        let a = find(&mut parent, e[0] as usize);
        let b = find(&mut parent, e[1] as usize);
        if a != b {
            parent[a] = b;
        }
    }
    // Boundary loops: union boundary edges by vertex.
    let mut bparent: Vec<usize> = (0..nv).collect();
    let mut on_boundary = vec![false; nv];
    for (e, ed) in topo.edges.iter().enumerate() {
        if topo.is_boundary_edge(e) {
            on_boundary[ed[0] as usize] = true;
            on_boundary[ed[1] as usize] = true;
            let a = find(&mut bparent, ed[0] as usize);
            let b = find(&mut bparent, ed[1] as usize);
            if a != b {
                bparent[a] = b;
            }
        }
    }
    let mut comp_id = std::collections::HashMap::new();
    let mut chi_c: Vec<i64> = Vec::new();
    let mut b_c: Vec<i64> = Vec::new();
    let mut vcomp = vec![0usize; nv];
    for (v, vc) in vcomp.iter_mut().enumerate() {
        let r = find(&mut parent, v);
        let n = comp_id.len();
        let id = *comp_id.entry(r).or_insert(n);
        if id == chi_c.len() {
            chi_c.push(0);
            b_c.push(0);
        }
        *vc = id;
        chi_c[id] += 1;
    }
    for e in &topo.edges {
        chi_c[vcomp[e[0] as usize]] -= 1;
    }
    for t in &mesh.faces {
        chi_c[vcomp[t[0] as usize]] += 1;
    }
    let mut loops = std::collections::HashSet::new();
    for v in 0..nv {
        if on_boundary[v] {
            let r = find(&mut bparent, v);
            if loops.insert(r) {
                b_c[vcomp[v]] += 1;
            }
        }
    }
    let genus: i64 = chi_c.iter().zip(&b_c).map(|(&c, &b)| (2 - c - b) / 2).sum();
    (comp_id.len(), loops.len(), genus)
}
