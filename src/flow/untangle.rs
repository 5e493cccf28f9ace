//! Local untangling of a surface map `T : N -> M` (issue 13, item 4): a flow that does not fold
//! keeps the folds of its start map T0 (BIM's 2-3% of the faces), and a chordal image triangle
//! can still point against the target where the flowed points sit on curved parts.
//!
//! A source face `(i, j, k)` is **flipped** when `<(P_j - P_i) x (P_k - P_i), n> < 0`, with `P`
//! the 3-D images and `n` the sum of the unit target face normals at the three images (the test
//! of `crate::metrics::quality`; collapsed images are not flipped).
//!
//! One pass visits the vertices of the flipped faces (Gauss-Seidel, ascending ids); for vertex v
//! with images `P_u` of its source one-ring neighbours u it tries the positions
//! `x = (1 - alpha) P_v + alpha mean_u(P_u)`, alpha = 1, 1/2, 1/4, each projected on the target
//! surface (the closest point over the target faces around the images of v and its neighbours:
//! a local barycentric/Laplacian smoothing step restricted to the surface), and keeps the first
//! that strictly lowers the number of flipped faces around v without collapsing one.
//! Passes repeat until none is flipped or `passes` is reached. Only vertices of flipped faces
//! move, so the map elsewhere is bit-identical.

use crate::mesh::{
    Mesh, SurfacePoint, Topology, add, closest_on_triangle, cross, dot, norm, scale, sub,
};

/// Parameters of [`untangle`].
#[derive(Clone, Debug, PartialEq)]
pub struct UntangleOptions {
    /// Gauss-Seidel passes over the vertices of flipped faces.
    pub passes: usize,
}

impl Default for UntangleOptions {
    fn default() -> Self {
        UntangleOptions { passes: 8 }
    }
}

/// What one call did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UntangleInfo {
    pub flipped_before: usize,
    pub flipped_after: usize,
    /// Vertex moves accepted (a vertex may move in several passes).
    pub moves: usize,
    pub passes: usize,
}

struct Ctx<'a> {
    source: &'a Mesh,
    src_topo: Topology,
    target: &'a Mesh,
    tgt_topo: &'a Topology,
    normals: Vec<[f64; 3]>,
}

impl Ctx<'_> {
    /// +1 flipped, 0 fine, -1 collapsed (for face `f` with images `pos`).
    fn state(&self, map: &[SurfacePoint], pos: &[[f64; 3]], f: usize) -> i8 {
        let t = self.source.faces[f];
        let p = t.map(|v| pos[v as usize]);
        let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        if norm(n) == 0.0 {
            return -1;
        }
        let nt = t.iter().fold([0.0; 3], |s, &v| {
            add(s, self.normals[map[v as usize].face as usize])
        });
        i8::from(dot(n, nt) < 0.0)
    }

    /// Flipped and collapsed counts around source vertex v.
    fn around(&self, map: &[SurfacePoint], pos: &[[f64; 3]], v: usize) -> (usize, usize) {
        let mut r = (0, 0);
        for &f in &self.src_topo.vertex_faces[v] {
            match self.state(map, pos, f as usize) {
                1 => r.0 += 1,
                -1 => r.1 += 1,
                _ => {}
            }
        }
        r
    }

    /// Closest point to `x` on the target faces incident to the corners of `faces`.
    fn project(&self, x: [f64; 3], faces: &[u32]) -> Option<SurfacePoint> {
        let mut best: Option<(f64, SurfacePoint)> = None;
        let mut seen: Vec<u32> = Vec::new();
        for &f in faces {
            for &c in &self.target.faces[f as usize] {
                for &g in &self.tgt_topo.vertex_faces[c as usize] {
                    if seen.contains(&g) {
                        continue;
                    }
                    seen.push(g);
                    let [a, b, cc] = self.target.face_points(g as usize);
                    let bary = closest_on_triangle(x, a, b, cc);
                    let q = add(
                        add(scale(a, bary[0]), scale(b, bary[1])),
                        scale(cc, bary[2]),
                    );
                    let d = norm(sub(q, x));
                    if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                        best = Some((d, SurfacePoint { face: g, bary }));
                    }
                }
            }
        }
        best.map(|b| b.1)
    }
}

/// The source faces whose image is flipped (module doc), ascending.
pub fn flipped_faces(source: &Mesh, target: &Mesh, map: &[SurfacePoint]) -> Vec<usize> {
    let ctx = Ctx {
        source,
        src_topo: Topology::new(source),
        target,
        tgt_topo: &Topology::new(target),
        normals: target.face_normals(),
    };
    let pos: Vec<[f64; 3]> = map.iter().map(|p| p.position(target)).collect();
    (0..source.n_faces())
        .filter(|&f| ctx.state(map, &pos, f) == 1)
        .collect()
}

/// Untangle `map` in place (module doc). `target_topo` is `Topology::new(target)`.
pub fn untangle(
    source: &Mesh,
    target: &Mesh,
    target_topo: &Topology,
    map: &mut [SurfacePoint],
    opts: &UntangleOptions,
) -> UntangleInfo {
    let ctx = Ctx {
        source,
        src_topo: Topology::new(source),
        target,
        tgt_topo: target_topo,
        normals: target.face_normals(),
    };
    let mut pos: Vec<[f64; 3]> = map.iter().map(|p| p.position(target)).collect();
    let flipped = |map: &[SurfacePoint], pos: &[[f64; 3]]| -> Vec<usize> {
        (0..source.n_faces())
            .filter(|&f| ctx.state(map, pos, f) == 1)
            .collect()
    };
    let mut bad = flipped(map, &pos);
    let mut info = UntangleInfo {
        flipped_before: bad.len(),
        ..Default::default()
    };
    // source one-ring neighbours
    let mut nbrs: Vec<Vec<u32>> = vec![Vec::new(); source.n_vertices()];
    for [i, j] in &ctx.src_topo.edges {
        nbrs[*i as usize].push(*j);
        nbrs[*j as usize].push(*i);
    }
    while !bad.is_empty() && info.passes < opts.passes {
        info.passes += 1;
        let mut verts: Vec<usize> = bad
            .iter()
            .flat_map(|&f| source.faces[f].iter().map(|&v| v as usize))
            .collect();
        verts.sort_unstable();
        verts.dedup();
        for v in verts {
            let (f0, c0) = ctx.around(map, &pos, v);
            if f0 == 0 || nbrs[v].is_empty() {
                continue;
            }
            let mean = scale(
                nbrs[v]
                    .iter()
                    .fold([0.0; 3], |s, &u| add(s, pos[u as usize])),
                1.0 / nbrs[v].len() as f64,
            );
            let mut faces: Vec<u32> = nbrs[v].iter().map(|&u| map[u as usize].face).collect();
            faces.push(map[v].face);
            let (old_p, old_x) = (map[v], pos[v]);
            for alpha in [1.0, 0.5, 0.25] {
                let x = add(scale(old_x, 1.0 - alpha), scale(mean, alpha));
                let Some(q) = ctx.project(x, &faces) else {
                    break;
                };
                map[v] = q;
                pos[v] = q.position(target);
                let (f1, c1) = ctx.around(map, &pos, v);
                if f1 < f0 && c1 <= c0 {
                    info.moves += 1;
                    break;
                }
                map[v] = old_p;
                pos[v] = old_x;
            }
        }
        bad = flipped(map, &pos);
    }
    info.flipped_after = bad.len();
    info
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;

    fn identity(m: &Mesh) -> Vec<SurfacePoint> {
        let t = Topology::new(m);
        (0..m.n_vertices() as u32)
            .map(|v| SurfacePoint::at_vertex(m, &t.vertex_faces, v).unwrap())
            .collect()
    }

    #[test]
    fn closest_point_on_a_triangle() {
        let (a, b, c) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let inside = closest_on_triangle([0.2, 0.3, 1.0], a, b, c);
        assert!((0..3).all(|i| (inside[i] - [0.5, 0.2, 0.3][i]).abs() < 1e-12));
        assert_eq!(
            closest_on_triangle([-1.0, -1.0, 0.0], a, b, c),
            [1.0, 0.0, 0.0]
        );
        let e = closest_on_triangle([1.0, 1.0, 0.0], a, b, c);
        assert!((e[1] - 0.5).abs() < 1e-12 && (e[2] - 0.5).abs() < 1e-12);
    }

    /// The identity of a sphere with a few vertices' images swapped with a neighbour (local
    /// folds): untangling removes every flipped face and leaves the other vertices alone.
    #[test]
    fn local_folds_are_removed_and_the_rest_is_untouched() {
        let m = generate::icosphere(3);
        let topo = Topology::new(&m);
        let mut map = identity(&m);
        // move a few vertices' images past a neighbour
        for &v in &[10usize, 200, 400] {
            let u = topo.edges.iter().find(|e| e[0] as usize == v).unwrap()[1] as usize;
            let (pv, pu) = (m.vertices[v], m.vertices[u]);
            let x = add(pu, scale(sub(pu, pv), 0.6));
            let faces: Vec<u32> = topo.vertex_faces[u].clone();
            let ctx = Ctx {
                source: &m,
                src_topo: Topology::new(&m),
                target: &m,
                tgt_topo: &topo,
                normals: m.face_normals(),
            };
            map[v] = ctx.project(x, &faces).unwrap();
        }
        let before = map.clone();
        let info = untangle(&m, &m, &topo, &mut map, &UntangleOptions::default());
        assert!(info.flipped_before > 0);
        assert_eq!(info.flipped_after, 0, "{info:?}");
        let moved: Vec<usize> = (0..m.n_vertices())
            .filter(|&v| map[v] != before[v])
            .collect();
        assert!(!moved.is_empty() && moved.len() <= 30, "{moved:?}");
        // an unfolded map is left as it is
        let mut id = identity(&m);
        let info = untangle(&m, &m, &topo, &mut id, &UntangleOptions::default());
        assert_eq!((info.flipped_before, info.moves), (0, 0));
        assert_eq!(id, identity(&m));
    }
}
