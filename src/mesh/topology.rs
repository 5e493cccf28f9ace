//! Connectivity of a triangle mesh: unique edges, face-edge incidence, edge-face adjacency and
//! vertex-face stars. Built once from the faces (O(F log F)); assumes an edge-manifold mesh for
//! `edge_faces` (at most two faces per edge — validation guarantees it).

use super::Mesh;

/// Edge-based connectivity.
///
/// Edge `e` joins `edges[e] = [i, j]` with `i < j` (its orientation is `i -> j`).
/// Face `f`'s local edge `c` is the edge opposite corner `c`, i.e. from `faces[f][(c+1)%3]` to
/// `faces[f][(c+2)%3]`; `face_edges[f][c]` is its id and `face_edge_signs[f][c]` is `+1` when that
/// CCW direction agrees with the edge orientation, `-1` otherwise.
#[derive(Clone, Debug)]
pub struct Topology {
    pub edges: Vec<[u32; 2]>,
    pub face_edges: Vec<[u32; 3]>,
    pub face_edge_signs: Vec<[i8; 3]>,
    /// The (up to two) faces on each edge; `u32::MAX` where there is none (boundary).
    /// The first face is the one in which the edge runs `i -> j` when one exists.
    pub edge_faces: Vec<[u32; 2]>,
    /// Faces incident to each vertex (unordered).
    pub vertex_faces: Vec<Vec<u32>>,
}

pub const NO_FACE: u32 = u32::MAX;

impl Topology {
    /// Build the connectivity. Edges with more than two faces keep only the first two in
    /// `edge_faces`; use [`crate::mesh::validate`] to reject such meshes first.
    pub fn new(mesh: &Mesh) -> Topology {
        let nf = mesh.n_faces();
        let mut half: Vec<(u32, u32, u32, u8)> = Vec::with_capacity(3 * nf);
        for (f, t) in mesh.faces.iter().enumerate() {
            for c in 0..3 {
                let a = t[(c + 1) % 3];
                let b = t[(c + 2) % 3];
                half.push((a.min(b), a.max(b), f as u32, c as u8));
            }
        }
        half.sort_unstable();
        let mut edges = Vec::new();
        let mut face_edges = vec![[0u32; 3]; nf];
        let mut face_edge_signs = vec![[0i8; 3]; nf];
        let mut edge_faces: Vec<[u32; 2]> = Vec::new();
        let mut k = 0;
        while k < half.len() {
            let (i, j, _, _) = half[k];
            let e = edges.len() as u32;
            edges.push([i, j]);
            let mut ef = [NO_FACE; 2];
            let mut l = k;
            while l < half.len() && half[l].0 == i && half[l].1 == j {
                let (_, _, f, c) = half[l];
                let t = mesh.faces[f as usize];
                let sign: i8 = if t[(c as usize + 1) % 3] == i { 1 } else { -1 };
                face_edges[f as usize][c as usize] = e;
                face_edge_signs[f as usize][c as usize] = sign;
                if sign == 1 && ef[0] == NO_FACE {
                    ef[0] = f;
                } else if ef[1] == NO_FACE {
                    ef[1] = f;
                } else if ef[0] == NO_FACE {
                    ef[0] = f;
                }
                l += 1;
            }
            if ef[0] == NO_FACE {
                ef.swap(0, 1);
            }
            edge_faces.push(ef);
            k = l;
        }
        let mut vertex_faces = vec![Vec::new(); mesh.n_vertices()];
        for (f, t) in mesh.faces.iter().enumerate() {
            for &v in t {
                if let Some(list) = vertex_faces.get_mut(v as usize) {
                    list.push(f as u32);
                }
            }
        }
        Topology {
            edges,
            face_edges,
            face_edge_signs,
            edge_faces,
            vertex_faces,
        }
    }

    pub fn n_edges(&self) -> usize {
        self.edges.len()
    }

    /// Whether edge `e` lies on the boundary (one incident face).
    pub fn is_boundary_edge(&self, e: usize) -> bool {
        self.edge_faces[e][1] == NO_FACE
    }

    /// The face across local edge `c` of face `f`, if any.
    pub fn neighbour(&self, f: usize, c: usize) -> Option<u32> {
        let e = self.face_edges[f][c] as usize;
        let [a, b] = self.edge_faces[e];
        let other = if a == f as u32 { b } else { a };
        (other != NO_FACE && other != f as u32).then_some(other)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;

    #[test]
    fn icosphere_counts_and_euler() {
        let m = generate::icosphere(2);
        let t = Topology::new(&m);
        let chi = m.n_vertices() as i64 - t.n_edges() as i64 + m.n_faces() as i64;
        assert_eq!(chi, 2);
        assert!(
            t.edge_faces
                .iter()
                .all(|f| f[0] != NO_FACE && f[1] != NO_FACE)
        );
        // every interior edge appears once in each direction
        for (e, ef) in t.edge_faces.iter().enumerate() {
            let s0 = (0..3)
                .find(|&c| t.face_edges[ef[0] as usize][c] == e as u32)
                .unwrap();
            let s1 = (0..3)
                .find(|&c| t.face_edges[ef[1] as usize][c] == e as u32)
                .unwrap();
            assert_eq!(t.face_edge_signs[ef[0] as usize][s0], 1);
            assert_eq!(t.face_edge_signs[ef[1] as usize][s1], -1);
        }
    }

    #[test]
    fn rectangle_has_boundary() {
        let m = generate::rectangle(1.0, 1.0, 4, 4);
        let t = Topology::new(&m);
        let nb = (0..t.n_edges()).filter(|&e| t.is_boundary_edge(e)).count();
        assert_eq!(nb, 16);
    }
}
