//! Approximate geodesic distances by Dijkstra on the edge graph (edge lengths in 3-D).
//!
//! Graph distances overestimate the true geodesic by a few percent on irregular meshes, which is
//! enough for what BIM uses them for (average geodesic distance, farthest-point sampling,
//! Gaussian smoothing of the blending weights). Choice: this replaces the heat method until a
//! shared geodesic module is available.

use crate::mesh::{Mesh, norm, sub};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Vertex adjacency in CSR form with edge lengths.
#[derive(Clone, Debug)]
pub struct EdgeGraph {
    pub offsets: Vec<usize>,
    pub targets: Vec<u32>,
    pub lengths: Vec<f64>,
}

#[derive(Clone, Copy, PartialEq)]
struct Item(f64, u32);
impl Eq for Item {}
impl Ord for Item {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.partial_cmp(&self.0)
            .unwrap_or(Ordering::Equal)
            .then(o.1.cmp(&self.1))
    }
}
impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

impl EdgeGraph {
    /// Build from the faces (each undirected edge once per direction).
    pub fn new(mesh: &Mesh) -> EdgeGraph {
        let n = mesh.n_vertices();
        let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(6 * mesh.n_faces());
        for t in &mesh.faces {
            for c in 0..3 {
                let (a, b) = (t[c], t[(c + 1) % 3]);
                pairs.push((a, b));
                pairs.push((b, a));
            }
        }
        pairs.sort_unstable();
        pairs.dedup();
        let mut offsets = vec![0usize; n + 1];
        for &(a, _) in &pairs {
            offsets[a as usize + 1] += 1;
        }
        for i in 0..n {
            offsets[i + 1] += offsets[i];
        }
        let targets: Vec<u32> = pairs.iter().map(|p| p.1).collect();
        let lengths = pairs
            .iter()
            .map(|&(a, b)| norm(sub(mesh.vertices[a as usize], mesh.vertices[b as usize])))
            .collect();
        EdgeGraph {
            offsets,
            targets,
            lengths,
        }
    }

    pub fn n_vertices(&self) -> usize {
        self.offsets.len() - 1
    }

    pub fn neighbours(&self, v: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        (self.offsets[v]..self.offsets[v + 1])
            .map(move |k| (self.targets[k] as usize, self.lengths[k]))
    }

    /// Multi-source Dijkstra, updating `dist` in place (entries only decrease). Vertices farther
    /// than `radius` are not expanded. Returns the vertices whose distance was set or lowered.
    pub fn relax_from(&self, sources: &[(usize, f64)], dist: &mut [f64], radius: f64) -> Vec<u32> {
        let mut heap = BinaryHeap::new();
        let mut touched = Vec::new();
        for &(s, d0) in sources {
            if d0 < dist[s] {
                dist[s] = d0;
                touched.push(s as u32);
                heap.push(Item(d0, s as u32));
            }
        }
        while let Some(Item(d, v)) = heap.pop() {
            let v = v as usize;
            if d > dist[v] {
                continue;
            }
            for (u, l) in self.neighbours(v) {
                let nd = d + l;
                if nd < dist[u] && nd <= radius {
                    dist[u] = nd;
                    touched.push(u as u32);
                    heap.push(Item(nd, u as u32));
                }
            }
        }
        touched
    }

    /// Distances from one vertex to all (infinite where unreachable).
    pub fn distances_from(&self, s: usize) -> Vec<f64> {
        let mut d = vec![f64::INFINITY; self.n_vertices()];
        self.relax_from(&[(s, 0.0)], &mut d, f64::INFINITY);
        d
    }

    /// Vertices within `radius` of `s`, with their distances (sparse row).
    pub fn ball(&self, s: usize, radius: f64, scratch: &mut [f64]) -> Vec<(u32, f64)> {
        let touched = self.relax_from(&[(s, 0.0)], scratch, radius);
        let mut out: Vec<(u32, f64)> = Vec::with_capacity(touched.len());
        for &v in &touched {
            let d = scratch[v as usize];
            if d.is_finite() {
                out.push((v, d));
                scratch[v as usize] = f64::INFINITY;
            }
        }
        out
    }

    /// Farthest-point sampling: `count` vertices, starting from `seed`; returns the samples and
    /// the distance of every vertex to its nearest sample.
    pub fn farthest_points(&self, seed: usize, count: usize) -> (Vec<usize>, Vec<f64>) {
        let n = self.n_vertices();
        let mut dist = vec![f64::INFINITY; n];
        let mut samples = vec![seed];
        self.relax_from(&[(seed, 0.0)], &mut dist, f64::INFINITY);
        while samples.len() < count.min(n) {
            let (far, &dmax) = dist
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.partial_cmp(b.1).unwrap_or(Ordering::Equal))
                .unwrap_or((0, &0.0));
            if dmax.is_nan() || dmax <= 0.0 || !dmax.is_finite() {
                break;
            }
            samples.push(far);
            self.relax_from(&[(far, 0.0)], &mut dist, f64::INFINITY);
        }
        (samples, dist)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;

    #[test]
    fn graph_distance_on_sphere_is_close_to_great_circle() {
        let m = generate::icosphere(4);
        let g = EdgeGraph::new(&m);
        let d = g.distances_from(0);
        let p0 = m.vertices[0];
        let mut worst: f64 = 0.0;
        for (v, &dv) in d.iter().enumerate() {
            let c = crate::mesh::dot(p0, m.vertices[v]).clamp(-1.0, 1.0);
            let exact = c.acos();
            assert!(dv + 1e-12 >= exact * 0.999, "graph distance below geodesic");
            worst = worst.max((dv - exact) / exact.max(0.3));
        }
        // Graph paths on an icosphere overestimate by up to ~22 % (zig-zag directions).
        assert!(worst < 0.25, "relative overestimate {worst}");
    }

    #[test]
    fn fps_spreads_samples() {
        let m = generate::icosphere(3);
        let g = EdgeGraph::new(&m);
        let (s, d) = g.farthest_points(0, 12);
        assert_eq!(s.len(), 12);
        let cover = d.iter().cloned().fold(0.0, f64::max);
        // 12 well-spread points on the unit sphere cover it within ~0.7 rad (icosahedron: 0.65).
        assert!(cover < 0.9, "covering radius {cover}");
    }
}
