//! Mesh simplification for the coarse-to-fine path of large meshes (`pipeline::multires`):
//! quadric edge collapse by meshoptimizer (`meshopt::simplify`, Garland-Heckbert error
//! quadrics, with its `Regularize` option for better-shaped triangles: the cotangent Laplacian
//! and the vector fields want them). The collapses keep vertices where they are, so the coarse
//! vertices are a subset of the fine ones ([`Simplified::fine_vertex`]).
//!
//! The result is checked against the input with [`validate_and_clean`]: same number of
//! components, boundary loops and genus, no more non-manifold vertices; otherwise
//! [`SimplifyError::TopologyChanged`] names what changed (the caller then keeps the full
//! resolution).

use super::Mesh;
use super::validate::{ValidationOptions, ValidationReport, validate_and_clean};

/// A simplified mesh and where its vertices come from.
#[derive(Clone, Debug)]
pub struct Simplified {
    /// The coarse mesh (validated, faces CCW as the input's).
    pub mesh: Mesh,
    /// For each coarse vertex, its id in the fine mesh (increasing).
    pub fine_vertex: Vec<u32>,
}

#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SimplifyError {
    #[error("cannot simplify: {0}")]
    Invalid(String),
    #[error("simplification changed the topology: {0}")]
    TopologyChanged(String),
}

/// The coarse topology facts that must survive simplification.
fn topology_facts(r: &ValidationReport) -> (usize, usize, i64, usize) {
    (
        r.components,
        r.boundary_loops,
        r.genus,
        r.nonmanifold_vertices,
    )
}

/// `2 |area|` below this times the longest edge squared makes a face degenerate here (the
/// collapses keep the input's exact positions, so the flat regions of a subdivided mesh give
/// exactly collinear triangles; `validate` would remove them and open holes).
const DEGENERATE_REL: f64 = 1e-9;

fn doubled_area_rel(m: &Mesh, f: usize) -> (f64, usize) {
    let p = m.face_points(f);
    let e = [0, 1, 2].map(|c| {
        let d = super::sub(p[(c + 2) % 3], p[(c + 1) % 3]);
        super::dot(d, d)
    });
    let longest = (0..3).fold(0, |b, c| if e[c] > e[b] { c } else { b });
    let n = super::cross(super::sub(p[1], p[0]), super::sub(p[2], p[0]));
    (super::norm(n) / e[longest].max(1e-300), longest)
}

/// Removes "fins": two faces on the same three vertices with opposite orientations (the
/// simplifier leaves one now and then; they make an edge shared by more than two faces). Their
/// third vertex, if no other face uses it, is dropped by validation afterwards.
fn remove_fins(m: &mut Mesh) {
    use std::collections::HashMap;
    let mut by_set: HashMap<[u32; 3], Vec<usize>> = HashMap::new();
    for (f, t) in m.faces.iter().enumerate() {
        let mut k = *t;
        k.sort_unstable();
        by_set.entry(k).or_default().push(f);
    }
    let mut drop = vec![false; m.n_faces()];
    for fs in by_set.values().filter(|fs| fs.len() == 2) {
        let (t, u) = (m.faces[fs[0]], m.faces[fs[1]]);
        let same = (0..3).any(|r| (0..3).all(|c| t[c] == u[(c + r) % 3]));
        if !same {
            drop[fs[0]] = true;
            drop[fs[1]] = true;
        }
    }
    let mut f = 0;
    m.faces.retain(|_| {
        f += 1;
        !drop[f - 1]
    });
}

/// Removes collinear faces (m, a, b), m on the segment ab, by flipping the edge ab with the
/// neighbouring face (b, a, c) into (b, m, c), (m, a, c): the two cover the same triangle
/// (b, a, c), with its orientation. A flip is done only when both new faces are non-degenerate and the edge mc is new.
fn flip_degenerate_faces(m: &mut Mesh) {
    use std::collections::HashMap;
    for _pass in 0..10 {
        let mut edge_face: HashMap<(u32, u32), usize> = HashMap::new();
        for (f, t) in m.faces.iter().enumerate() {
            for c in 0..3 {
                edge_face.insert((t[c], t[(c + 1) % 3]), f);
            }
        }
        let mut changed = false;
        let mut touched = vec![false; m.n_faces()];
        for f in 0..m.n_faces() {
            let (rel, longest) = doubled_area_rel(m, f);
            if rel > DEGENERATE_REL || touched[f] {
                continue;
            }
            // f = (mid, a, b) with its longest edge a -> b; g = (b, a, c) across it
            let t = m.faces[f];
            let (a, b, mid) = (t[(longest + 1) % 3], t[(longest + 2) % 3], t[longest]);
            let Some(&g) = edge_face.get(&(b, a)) else {
                continue;
            };
            if touched[g] {
                continue;
            }
            let tg = m.faces[g];
            let Some(&c) = tg.iter().find(|&&v| v != a && v != b) else {
                continue;
            };
            if c == mid || edge_face.contains_key(&(mid, c)) || edge_face.contains_key(&(c, mid)) {
                continue;
            }
            let (old_f, old_g) = (m.faces[f], m.faces[g]);
            m.faces[f] = [b, mid, c];
            m.faces[g] = [mid, a, c];
            if doubled_area_rel(m, f).0 <= DEGENERATE_REL
                || doubled_area_rel(m, g).0 <= DEGENERATE_REL
            {
                m.faces[f] = old_f;
                m.faces[g] = old_g;
                continue;
            }
            edge_face.remove(&(a, b));
            edge_face.remove(&(b, a));
            for (h, t) in [(f, m.faces[f]), (g, m.faces[g])] {
                for c in 0..3 {
                    edge_face.insert((t[c], t[(c + 1) % 3]), h);
                }
            }
            touched[f] = true;
            touched[g] = true;
            changed = true;
        }
        if !changed {
            break;
        }
    }
}

/// Simplify `mesh` (validated: manifold edges, CCW faces) to about `target_vertices` vertices.
/// `fine_report` is the validation report of `mesh` (its topology facts are compared with the
/// result's). A mesh with no more than `target_vertices` vertices is returned as it is.
pub fn simplify_to(
    mesh: &Mesh,
    fine_report: &ValidationReport,
    target_vertices: usize,
) -> Result<Simplified, SimplifyError> {
    let n = mesh.n_vertices();
    if target_vertices < 4 {
        return Err(SimplifyError::Invalid(format!(
            "target of {target_vertices} vertices (at least 4)"
        )));
    }
    if n <= target_vertices {
        return Ok(Simplified {
            mesh: mesh.clone(),
            fine_vertex: (0..n as u32).collect(),
        });
    }
    let positions: Vec<[f32; 3]> = mesh
        .vertices
        .iter()
        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
        .collect();
    let indices: Vec<u32> = mesh.faces.iter().flatten().copied().collect();
    let bytes = meshopt::typed_to_bytes(&positions);
    let adapter = meshopt::VertexDataAdapter::new(bytes, 12, 0)
        .map_err(|e| SimplifyError::Invalid(format!("vertex data: {e}")))?;
    // Faces ~ 2 V on a closed surface: the index target is 6 per target vertex. The error bound
    // (relative to the mesh's extent) is left open: the vertex count decides.
    let target_indices = 6 * target_vertices;
    let out = meshopt::simplify(
        &indices,
        &adapter,
        target_indices,
        1.0,
        meshopt::SimplifyOptions::Regularize,
        None,
    );
    if out.len() < 12 || !out.len().is_multiple_of(3) {
        return Err(SimplifyError::Invalid(format!(
            "the simplifier returned {} indices",
            out.len()
        )));
    }
    let mut used = vec![false; n];
    for &v in &out {
        used[v as usize] = true;
    }
    let fine_vertex: Vec<u32> = (0..n as u32).filter(|&v| used[v as usize]).collect();
    let mut coarse_id = vec![u32::MAX; n];
    for (i, &v) in fine_vertex.iter().enumerate() {
        coarse_id[v as usize] = i as u32;
    }
    let faces: Vec<[u32; 3]> = out
        .chunks_exact(3)
        .map(|t| {
            [
                coarse_id[t[0] as usize],
                coarse_id[t[1] as usize],
                coarse_id[t[2] as usize],
            ]
        })
        .collect();
    let vertices = fine_vertex
        .iter()
        .map(|&v| mesh.vertices[v as usize])
        .collect();
    let mut raw = Mesh::new(vertices, faces);
    remove_fins(&mut raw);
    flip_degenerate_faces(&mut raw);
    let clean = validate_and_clean(&raw, &ValidationOptions::default())
        .map_err(|e| SimplifyError::TopologyChanged(e.to_string()))?;
    let (before, after) = (topology_facts(fine_report), topology_facts(&clean.report));
    // Same components, boundary loops and genus; no more non-manifold vertices than before.
    if (before.0, before.1, before.2) != (after.0, after.1, after.2)
        || after.3 > before.3
        || clean.report.removed_component_faces > 0
    {
        return Err(SimplifyError::TopologyChanged(format!(
            "(components, boundary loops, genus, non-manifold vertices) {before:?} -> {after:?} \
             ({} degenerate and {} duplicate faces removed)",
            clean.report.removed_degenerate_faces, clean.report.removed_duplicate_faces
        )));
    }
    let fine_vertex = clean
        .new_to_old
        .iter()
        .map(|&c| fine_vertex[c as usize])
        .collect();
    Ok(Simplified {
        mesh: clean.mesh,
        fine_vertex,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate::{ellipsoid, icosphere, punch_holes, subdivide_midpoint, torus};

    fn report(m: &Mesh) -> ValidationReport {
        validate_and_clean(m, &ValidationOptions::default())
            .expect("valid test mesh")
            .report
    }

    #[test]
    fn a_sphere_keeps_its_shape_and_its_vertices_are_a_subset() {
        let fine = icosphere(5); // 10242 vertices on the unit sphere
        let s = simplify_to(&fine, &report(&fine), 1000).expect("simplified");
        let n = s.mesh.n_vertices();
        assert!((700..=1300).contains(&n), "{n} vertices");
        assert_eq!(s.fine_vertex.len(), n);
        assert!(s.fine_vertex.windows(2).all(|w| w[0] < w[1]));
        for (i, &v) in s.fine_vertex.iter().enumerate() {
            assert_eq!(s.mesh.vertices[i], fine.vertices[v as usize]);
        }
        let r = report(&s.mesh);
        assert!(r.closed);
        assert_eq!(r.genus, 0);
        // Area of the inscribed polyhedron: within 2% of the sphere's 4 pi, and outward faces.
        assert!((s.mesh.area() / (4.0 * std::f64::consts::PI) - 1.0).abs() < 0.02);
        let outward = s.mesh.faces.iter().enumerate().all(|(f, _)| {
            let [a, b, c] = s.mesh.face_points(f);
            let nrm = crate::mesh::cross(crate::mesh::sub(b, a), crate::mesh::sub(c, a));
            crate::mesh::dot(nrm, a) > 0.0
        });
        assert!(outward);
    }

    #[test]
    fn a_midpoint_subdivided_mesh_simplifies_without_degenerate_faces() {
        // Flat 4-to-1 faces: the collapses leave exactly collinear triangles that are flipped away.
        let fine = subdivide_midpoint(&subdivide_midpoint(&ellipsoid(3, [1.0, 0.8, 0.6])));
        let r0 = report(&fine);
        let s = simplify_to(&fine, &r0, 1500).expect("simplified");
        let r = report(&s.mesh);
        assert_eq!(r.removed_degenerate_faces, 0);
        assert!(r.closed && r.genus == 0);
        for f in 0..s.mesh.n_faces() {
            assert!(doubled_area_rel(&s.mesh, f).0 > DEGENERATE_REL, "face {f}");
        }
    }

    #[test]
    fn a_fin_is_removed_and_a_rotated_duplicate_is_not() {
        let mut m = icosphere(1);
        let t = m.faces[0];
        m.faces.push([t[1], t[0], t[2]]); // same vertices, opposite orientation: a fin
        let t1 = m.faces[1];
        m.faces.push([t1[1], t1[2], t1[0]]); // a rotation of faces[1]: same orientation
        let n = m.n_faces();
        remove_fins(&mut m);
        assert_eq!(m.n_faces(), n - 2);
        assert!(!m.faces.contains(&t));
        assert!(m.faces.contains(&t1));
    }

    #[test]
    fn holes_and_genus_survive() {
        let (holed, _) = punch_holes(&icosphere(5), &[[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], 0.3);
        let r0 = report(&holed);
        assert_eq!(r0.boundary_loops, 2);
        let s = simplify_to(&holed, &r0, 1500).expect("simplified");
        let r = report(&s.mesh);
        assert_eq!((r.boundary_loops, r.genus, r.components), (2, 0, 1));
        let t = torus(2.0, 0.7, 120, 60);
        let s = simplify_to(&t, &report(&t), 800).expect("simplified torus");
        assert_eq!(report(&s.mesh).genus, 1);
    }

    #[test]
    fn a_small_mesh_is_returned_whole_and_a_tiny_target_is_refused() {
        let m = icosphere(2);
        let s = simplify_to(&m, &report(&m), 10_000).expect("unchanged");
        assert_eq!(s.mesh, m);
        assert!(matches!(
            simplify_to(&m, &report(&m), 3),
            Err(SimplifyError::Invalid(_))
        ));
    }
}
