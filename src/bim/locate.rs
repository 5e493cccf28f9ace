//! Point location in a flat (1-to-4 mid-edge) mesh: nearest flat node by a 2-D k-d tree, then a
//! straight walk across triangles towards the query. When the walk leaves the flat mesh (the
//! holes left by the cut face, i.e. the neighbourhood of infinity) or does not converge, the
//! query is snapped to the nearest flat node, as in Kim's code; such fallbacks are counted.

use super::flatten::{Flattening, signed_area, sub_to_face_bary};
use super::mobius::C64;
use crate::mesh::{Mesh, SurfacePoint, Topology};

/// A static 2-D k-d tree over points (median splits, implicit layout).
#[derive(Clone, Debug)]
pub struct KdTree2 {
    pts: Vec<C64>,
    /// Point ids permuted into tree order.
    order: Vec<u32>,
}

impl KdTree2 {
    pub fn new(points: &[C64], ids: Vec<u32>) -> KdTree2 {
        let mut order = ids;
        fn build(pts: &[C64], ids: &mut [u32], depth: usize) {
            if ids.len() <= 1 {
                return;
            }
            let mid = ids.len() / 2;
            let key = |i: &u32| {
                let p = pts[*i as usize];
                if depth.is_multiple_of(2) { p.re } else { p.im }
            };
            ids.select_nth_unstable_by(mid, |a, b| key(a).total_cmp(&key(b)));
            let (l, r) = ids.split_at_mut(mid);
            build(pts, l, depth + 1);
            build(pts, &mut r[1..], depth + 1);
        }
        build(points, &mut order, 0);
        KdTree2 {
            pts: points.to_vec(),
            order,
        }
    }

    /// The nearest point id to `q` (None if empty).
    pub fn nearest(&self, q: C64) -> Option<u32> {
        let mut best = (f64::INFINITY, u32::MAX);
        self.search(&self.order, 0, q, &mut best);
        (best.1 != u32::MAX).then_some(best.1)
    }

    fn search(&self, ids: &[u32], depth: usize, q: C64, best: &mut (f64, u32)) {
        if ids.is_empty() {
            return;
        }
        let mid = ids.len() / 2;
        let id = ids[mid];
        let p = self.pts[id as usize];
        let d = (p - q).norm_sqr();
        if d < best.0 {
            *best = (d, id);
        }
        let diff = if depth.is_multiple_of(2) {
            q.re - p.re
        } else {
            q.im - p.im
        };
        let (near, far) = if diff < 0.0 {
            (&ids[..mid], &ids[mid + 1..])
        } else {
            (&ids[mid + 1..], &ids[..mid])
        };
        self.search(near, depth + 1, q, best);
        if diff * diff < best.0 {
            self.search(far, depth + 1, q, best);
        }
    }
}

/// Point locator for one flattening.
#[derive(Clone, Debug)]
pub struct Locator {
    nodes: Vec<C64>,
    tris: Vec<[u32; 3]>,
    origin: Vec<(u32, u8)>,
    /// Triangle across the side opposite each corner (u32::MAX: none).
    adj: Vec<[u32; 3]>,
    /// One flat triangle per node (u32::MAX if the node is in none).
    node_tri: Vec<u32>,
    kd: KdTree2,
    n_vertices: usize,
    /// (vertex -> a face holding it), (edge -> a face and its local index)
    vertex_face: Vec<(u32, u8)>,
    edge_face: Vec<(u32, u8)>,
    max_steps: usize,
}

/// Result of a location: the surface point on the original mesh, and whether it was snapped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Location {
    pub point: SurfacePoint,
    pub snapped: bool,
}

impl Locator {
    pub fn new(mesh: &Mesh, topo: &Topology, fl: &Flattening) -> Locator {
        let nn = fl.nodes.len();
        let flat = Mesh::new(
            fl.nodes.iter().map(|z| [z.re, z.im, 0.0]).collect(),
            fl.tris.clone(),
        );
        let ft = Topology::new(&flat);
        let adj = (0..fl.tris.len())
            .map(|t| [0, 1, 2].map(|c| ft.neighbour(t, c).unwrap_or(u32::MAX)))
            .collect();
        let mut node_tri = vec![u32::MAX; nn];
        for (t, tri) in fl.tris.iter().enumerate() {
            for &v in tri {
                if node_tri[v as usize] == u32::MAX {
                    node_tri[v as usize] = t as u32;
                }
            }
        }
        let ids: Vec<u32> = (0..nn as u32)
            .filter(|&v| node_tri[v as usize] != u32::MAX)
            .collect();
        let kd = KdTree2::new(&fl.nodes, ids);
        let mut vertex_face = vec![(0u32, 0u8); mesh.n_vertices()];
        for (f, t) in mesh.faces.iter().enumerate() {
            for c in 0..3 {
                vertex_face[t[c] as usize] = (f as u32, c as u8);
            }
        }
        let mut edge_face = vec![(0u32, 0u8); topo.n_edges()];
        for (f, fe) in topo.face_edges.iter().enumerate() {
            for c in 0..3 {
                edge_face[fe[c] as usize] = (f as u32, c as u8);
            }
        }
        let max_steps = 64 + 4 * (fl.tris.len() as f64).sqrt() as usize;
        Locator {
            nodes: fl.nodes.clone(),
            tris: fl.tris.clone(),
            origin: fl.origin.clone(),
            adj,
            node_tri,
            kd,
            n_vertices: fl.n_vertices,
            vertex_face,
            edge_face,
            max_steps,
        }
    }

    /// The flat position of original vertex `v`.
    pub fn vertex_position(&self, v: usize) -> C64 {
        self.nodes[v]
    }

    /// The surface point of a flat node.
    fn node_point(&self, node: usize) -> SurfacePoint {
        let mut bary = [0.0; 3];
        if node < self.n_vertices {
            let (f, c) = self.vertex_face[node];
            bary[c as usize] = 1.0;
            SurfacePoint { face: f, bary }
        } else {
            let (f, c) = self.edge_face[node - self.n_vertices];
            bary[(c as usize + 1) % 3] = 0.5;
            bary[(c as usize + 2) % 3] = 0.5;
            SurfacePoint { face: f, bary }
        }
    }

    fn to_surface(&self, t: usize, g: [f64; 3]) -> SurfacePoint {
        let (f, kind) = self.origin[t];
        let mut b = sub_to_face_bary(kind, g);
        let s: f64 = b.iter().map(|x| x.max(0.0)).sum();
        for x in b.iter_mut() {
            *x = x.max(0.0) / s;
        }
        SurfacePoint { face: f, bary: b }
    }

    /// Locate the flat point `w`; `None` only for a non-finite query.
    pub fn locate(&self, w: C64) -> Option<Location> {
        if !w.is_finite() {
            return None;
        }
        let node = self.kd.nearest(w)? as usize;
        let mut t = self.node_tri[node] as usize;
        let mut prev = usize::MAX;
        for _ in 0..self.max_steps {
            let [i, j, k] = self.tris[t].map(|v| self.nodes[v as usize]);
            let area = signed_area(i, j, k);
            if area > 0.0 {
                let g = [
                    signed_area(w, j, k) / area,
                    signed_area(i, w, k) / area,
                    signed_area(i, j, w) / area,
                ];
                let (c, gmin) = g
                    .iter()
                    .enumerate()
                    .fold(
                        (0, f64::INFINITY),
                        |acc, (c, &x)| if x < acc.1 { (c, x) } else { acc },
                    );
                if gmin >= -1e-12 {
                    return Some(Location {
                        point: self.to_surface(t, g),
                        snapped: false,
                    });
                }
                // Cross the most violated side; avoid stepping straight back.
                let mut next = self.adj[t][c] as usize;
                if next == prev {
                    let alt = (0..3)
                        .filter(|&d| d != c && g[d] < 0.0)
                        .map(|d| self.adj[t][d] as usize)
                        .next();
                    if let Some(a) = alt {
                        next = a;
                    }
                }
                if next == u32::MAX as usize {
                    break;
                }
                prev = t;
                t = next;
            } else {
                // Folded triangle: no reliable direction; leave by any side.
                let next = self.adj[t]
                    .iter()
                    .find(|&&a| a != u32::MAX && a as usize != prev);
                match next {
                    Some(&a) => {
                        prev = t;
                        t = a as usize;
                    }
                    None => break,
                }
            }
        }
        Some(Location {
            point: self.node_point(node),
            snapped: true,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bim::flatten::{best_face_at, flatten};
    use crate::mesh::generate;

    #[test]
    fn kd_tree_finds_the_nearest_point() {
        let pts: Vec<C64> = (0..500)
            .map(|i| {
                let t = i as f64 * 0.7;
                C64::new(
                    t.sin() * (1.0 + 0.01 * i as f64),
                    (1.3 * t).cos() * 0.001 * i as f64,
                )
            })
            .collect();
        let kd = KdTree2::new(&pts, (0..500).collect());
        for q in [
            C64::new(0.1, 0.2),
            C64::new(-3.0, 0.0),
            C64::new(0.5, -0.01),
        ] {
            let brute = (0..500)
                .min_by(|&a, &b| (pts[a] - q).norm_sqr().total_cmp(&(pts[b] - q).norm_sqr()))
                .unwrap();
            let got = kd.nearest(q).unwrap() as usize;
            assert_eq!((pts[got] - q).norm_sqr(), (pts[brute] - q).norm_sqr());
        }
    }

    /// Locating the flat image of a surface point returns that surface point.
    #[test]
    fn location_inverts_the_flattening() {
        let mesh = generate::capsule(0.5, 1.0, 24, 10, 8);
        let topo = Topology::new(&mesh);
        let cut = best_face_at(&mesh, &topo, 0).unwrap();
        let fl = flatten(&mesh, &topo, cut, mesh.n_vertices() - 1).unwrap();
        let loc = Locator::new(&mesh, &topo, &fl);
        let n = mesh.n_vertices();
        let mut snapped = 0;
        let mut checked = 0;
        for (f, t) in mesh.faces.iter().enumerate() {
            if fl.dropped.contains(&(f as u32)) || t.iter().any(|v| mesh.faces[cut].contains(v)) {
                continue;
            }
            // a point in the central triangle: interpolate mid-edge coordinates
            let b = [0.3, 0.3, 0.4];
            let (kind, g) = crate::bim::flatten::face_bary_to_sub(b);
            assert_eq!(kind, crate::bim::flatten::CENTRAL);
            let fe = topo.face_edges[f];
            let mut w = C64::ZERO;
            for c in 0..3 {
                w = w + fl.nodes[n + fe[c] as usize] * g[c];
            }
            let l = loc.locate(w).unwrap();
            checked += 1;
            if l.snapped {
                snapped += 1;
                continue;
            }
            let p = l.point.position(&mesh);
            let q = SurfacePoint {
                face: f as u32,
                bary: b,
            }
            .position(&mesh);
            assert!(crate::mesh::norm(crate::mesh::sub(p, q)) < 1e-9);
        }
        assert!(checked > 1000);
        assert_eq!(snapped, 0);
    }
}
