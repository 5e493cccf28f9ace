//! Quantities computed on a mesh once, on first request (geometry-central's `require*()` idea):
//! a [`MeshGeometry`] borrows a [`Mesh`] and caches its connectivity ([`Topology`]), per-face
//! frames ([`FaceFrames`]: unit normals, areas, hat-function gradients), vertex adjacency,
//! vertex components, boundary loops and genus. Each quantity is built by the first call that needs it and shared by
//! every later one (the caches are `OnceLock`s, so a `&MeshGeometry` can be used from rayon
//! threads). Stages that need the same quantity of the same mesh take the same `&MeshGeometry`
//! instead of rebuilding it; the values are those of the direct constructors (`Topology::new`,
//! `FaceFrames::new`, [`Mesh::face_areas`], [`Mesh::face_normals`]) bit for bit.
//!
//! The mesh is borrowed immutably for the geometry's lifetime, so a cache can never go stale.

use super::holes::{BoundaryLoop, boundary_loops};
use super::{Mesh, Topology, cross, norm, scale, sub};
use crate::linalg::vertex_components;
use std::sync::OnceLock;

/// Per-face geometry used by gradients, operators and the flow tracer.
#[derive(Clone, Debug)]
pub struct FaceFrames {
    /// Unit outward normals (n_F; the zero vector for a degenerate face), equal to
    /// [`Mesh::face_normals`].
    pub normals: Vec<[f64; 3]>,
    /// Areas (n_F), equal to [`Mesh::face_areas`].
    pub areas: Vec<f64>,
    /// `grad lambda_c` of the three barycentric (hat) functions of each face: `n x e_c / (2 A)`
    /// with `e_c` the CCW edge opposite corner c (zero for a degenerate face).
    pub hat_grads: Vec<[[f64; 3]; 3]>,
}

impl FaceFrames {
    pub fn new(mesh: &Mesh) -> FaceFrames {
        let nf = mesh.n_faces();
        let mut normals = Vec::with_capacity(nf);
        let mut areas = Vec::with_capacity(nf);
        let mut hat_grads = Vec::with_capacity(nf);
        for f in 0..nf {
            let p = mesh.face_points(f);
            let ns = cross(sub(p[1], p[0]), sub(p[2], p[0]));
            let l = norm(ns);
            let n = if l > 0.0 {
                scale(ns, 1.0 / l)
            } else {
                [0.0; 3]
            };
            let a = 0.5 * l;
            let mut g = [[0.0; 3]; 3];
            if a > 0.0 {
                for (c, gc) in g.iter_mut().enumerate() {
                    let e = sub(p[(c + 2) % 3], p[(c + 1) % 3]);
                    *gc = scale(cross(n, e), 1.0 / (2.0 * a));
                }
            }
            normals.push(n);
            areas.push(a);
            hat_grads.push(g);
        }
        FaceFrames {
            normals,
            areas,
            hat_grads,
        }
    }
}

/// Connected components of the vertex graph (faces sharing a vertex are connected; a vertex in
/// no face is its own component).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Components {
    /// Component of each vertex (n_V), numbered `0..count` in the order of their smallest vertex.
    pub vertex: Vec<usize>,
    pub count: usize,
}

/// The neighbours of every vertex in CSR form: those of vertex v are
/// `neighbours[offsets[v]..offsets[v + 1]]`, ascending, without repeats (`offsets` has n_V + 1
/// entries). Two vertices are neighbours when they share a face edge.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VertexAdjacency {
    pub offsets: Vec<usize>,
    pub neighbours: Vec<u32>,
}

impl VertexAdjacency {
    /// From the faces of a mesh with `n` vertices.
    pub fn new(n: usize, faces: &[[u32; 3]]) -> VertexAdjacency {
        let mut nb: Vec<Vec<u32>> = vec![Vec::new(); n];
        for f in faces {
            for c in 0..3 {
                let (a, b) = (f[c], f[(c + 1) % 3]);
                nb[a as usize].push(b);
                nb[b as usize].push(a);
            }
        }
        let mut offsets = Vec::with_capacity(n + 1);
        let mut neighbours = Vec::new();
        offsets.push(0);
        for mut l in nb {
            l.sort_unstable();
            l.dedup();
            neighbours.extend_from_slice(&l);
            offsets.push(neighbours.len());
        }
        VertexAdjacency {
            offsets,
            neighbours,
        }
    }

    /// The neighbours of vertex `v`, ascending.
    pub fn of(&self, v: usize) -> &[u32] {
        &self.neighbours[self.offsets[v]..self.offsets[v + 1]]
    }
}

/// A mesh and the quantities computed on it so far (module doc).
#[derive(Debug)]
pub struct MeshGeometry<'m> {
    mesh: &'m Mesh,
    topology: OnceLock<Topology>,
    frames: OnceLock<FaceFrames>,
    adjacency: OnceLock<VertexAdjacency>,
    components: OnceLock<Components>,
    boundary_loops: OnceLock<Vec<BoundaryLoop>>,
}

impl<'m> MeshGeometry<'m> {
    /// Nothing is computed until it is asked for.
    pub fn new(mesh: &'m Mesh) -> Self {
        MeshGeometry {
            mesh,
            topology: OnceLock::new(),
            frames: OnceLock::new(),
            adjacency: OnceLock::new(),
            components: OnceLock::new(),
            boundary_loops: OnceLock::new(),
        }
    }

    pub fn mesh(&self) -> &'m Mesh {
        self.mesh
    }

    /// Edges, face-edge incidence, edge faces and vertex stars (`Topology::new`, once).
    pub fn topology(&self) -> &Topology {
        self.topology.get_or_init(|| Topology::new(self.mesh))
    }

    /// Unit normals, areas and hat gradients of the faces (`FaceFrames::new`, once).
    pub fn face_frames(&self) -> &FaceFrames {
        self.frames.get_or_init(|| FaceFrames::new(self.mesh))
    }

    /// Face areas (n_F), from [`Self::face_frames`].
    pub fn face_areas(&self) -> &[f64] {
        &self.face_frames().areas
    }

    /// Unit outward face normals (n_F), from [`Self::face_frames`].
    pub fn face_normals(&self) -> &[[f64; 3]] {
        &self.face_frames().normals
    }

    /// Total area, the sum of [`Self::face_areas`] in face order (equal to [`Mesh::area`]).
    pub fn area(&self) -> f64 {
        self.face_areas().iter().sum()
    }

    /// Vertex neighbours in CSR form ([`VertexAdjacency::new`], once).
    pub fn vertex_adjacency(&self) -> &VertexAdjacency {
        self.adjacency
            .get_or_init(|| VertexAdjacency::new(self.mesh.n_vertices(), &self.mesh.faces))
    }

    /// Components of the vertex graph (`linalg::vertex_components`, once).
    pub fn components(&self) -> &Components {
        self.components.get_or_init(|| {
            let (vertex, count) = vertex_components(self.mesh.n_vertices(), &self.mesh.faces);
            Components { vertex, count }
        })
    }

    /// The boundary loops ([`super::holes::boundary_loops`] on [`Self::topology`], once).
    pub fn boundary_loops(&self) -> &[BoundaryLoop] {
        self.boundary_loops
            .get_or_init(|| boundary_loops(self.mesh, self.topology()))
    }

    /// Euler characteristic `V - E + F` of the whole mesh.
    pub fn euler_characteristic(&self) -> i64 {
        self.mesh.n_vertices() as i64 - self.topology().n_edges() as i64
            + self.mesh.n_faces() as i64
    }

    /// Genus `sum_c (2 - chi_c - b_c) / 2` over the components `c` that have faces (`chi_c` the
    /// component's Euler characteristic, `b_c` its boundary loops), for an edge-manifold,
    /// vertex-manifold mesh. A pinched vertex is counted once, so it lowers `chi_c` by one per
    /// extra fan; [`super::validate::validate_and_clean`] reports the genus of the fan-split
    /// surface instead. `None` when some component's count is odd (not a manifold surface).
    pub fn genus(&self) -> Option<u64> {
        let comps = self.components();
        let topo = self.topology();
        let mut chi = vec![0i64; comps.count];
        let mut has_face = vec![false; comps.count];
        for (v, &c) in comps.vertex.iter().enumerate() {
            if !self.topology().vertex_faces[v].is_empty() {
                chi[c] += 1;
            }
        }
        for e in &topo.edges {
            chi[comps.vertex[e[0] as usize]] -= 1;
        }
        for f in &self.mesh.faces {
            let c = comps.vertex[f[0] as usize];
            chi[c] += 1;
            has_face[c] = true;
        }
        for lp in self.boundary_loops() {
            if let Some(&v) = lp.vertices.first() {
                chi[comps.vertex[v as usize]] += 1;
            }
        }
        let mut genus = 0u64;
        for (c, &x) in chi.iter().enumerate() {
            if !has_face[c] {
                continue;
            }
            // x = chi_c + b_c = 2 - 2 g_c
            let twice = 2 - x;
            if twice < 0 || twice % 2 != 0 {
                return None;
            }
            genus += (twice / 2) as u64;
        }
        Some(genus)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;

    #[test]
    fn cached_quantities_equal_the_direct_ones_bit_for_bit() {
        let m = generate::ellipsoid(2, [1.0, 0.7, 0.4]);
        let g = MeshGeometry::new(&m);
        let t = Topology::new(&m);
        assert_eq!(g.topology().edges, t.edges);
        assert_eq!(g.topology().face_edges, t.face_edges);
        assert_eq!(g.topology().edge_faces, t.edge_faces);
        assert_eq!(g.topology().vertex_faces, t.vertex_faces);
        let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(g.face_areas()), bits(&m.face_areas()));
        let flat = |x: &[[f64; 3]]| x.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(flat(g.face_normals()), flat(&m.face_normals()));
        assert_eq!(g.area().to_bits(), m.area().to_bits());
        // computed once: the same allocation on every call
        assert!(std::ptr::eq(g.topology(), g.topology()));
        assert!(std::ptr::eq(g.face_frames(), g.face_frames()));
    }

    #[test]
    fn adjacency_is_the_edge_graph_of_the_topology() {
        let m = generate::torus(2.0, 0.5, 12, 7);
        let g = MeshGeometry::new(&m);
        let adj = g.vertex_adjacency();
        let mut from_edges = vec![Vec::new(); m.n_vertices()];
        for &[i, j] in &g.topology().edges {
            from_edges[i as usize].push(j);
            from_edges[j as usize].push(i);
        }
        for (v, l) in from_edges.iter_mut().enumerate() {
            l.sort_unstable();
            assert_eq!(adj.of(v), &l[..], "vertex {v}");
        }
        assert_eq!(adj.offsets.len(), m.n_vertices() + 1);
    }

    #[test]
    fn genus_and_loops_of_sphere_torus_disc_and_two_pieces() {
        let sphere = generate::icosphere(1);
        let g = MeshGeometry::new(&sphere);
        assert_eq!((g.genus(), g.boundary_loops().len()), (Some(0), 0));
        assert_eq!(g.euler_characteristic(), 2);
        let torus = generate::torus(2.0, 0.5, 16, 8);
        assert_eq!(MeshGeometry::new(&torus).genus(), Some(1));
        let disc = generate::rectangle(1.0, 1.0, 4, 4);
        let g = MeshGeometry::new(&disc);
        assert_eq!((g.genus(), g.boundary_loops().len()), (Some(0), 1));
        assert_eq!(g.components().count, 1);
        // a sphere and a torus side by side: 2 components, genus 0 + 1
        let mut both = sphere.clone();
        let off = both.n_vertices() as u32;
        both.vertices
            .extend(torus.vertices.iter().map(|p| [p[0] + 10.0, p[1], p[2]]));
        both.faces
            .extend(torus.faces.iter().map(|f| f.map(|v| v + off)));
        let g = MeshGeometry::new(&both);
        assert_eq!(g.components().count, 2);
        assert_eq!(g.genus(), Some(1));
    }
}
