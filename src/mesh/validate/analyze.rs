//! The edge and vertex analysis of a triangle list behind [`super::validate_and_clean`]: edge
//! manifoldness and orientation (step 6-7), vertex fans (step 8), edge-connected components
//! (step 9) and, per component, split-vertex, edge and boundary-loop counts for the genus.

use super::ValidationError;
use crate::linalg::UnionFind;
use crate::mesh::{norm, sub};
use std::collections::HashSet;

/// Connectivity of a triangle list, after the edge checks.
pub(super) struct Analysis {
    pub(super) edges: usize,
    /// Sum of the lengths of the unique edges.
    pub(super) edge_length_sum: f64,
    pub(super) boundary_edges: usize,
    /// Component (0-based, numbered by first face) of each face.
    pub(super) face_comp: Vec<u32>,
    pub(super) n_comp: usize,
    /// Per component: fans (split vertices), edges, boundary loops.
    pub(super) comp_fans: Vec<i64>,
    pub(super) comp_edges: Vec<i64>,
    pub(super) comp_loops: Vec<i64>,
    /// Vertices with more than one fan, with the first face of each fan: `(vertex, faces)`.
    pub(super) nonmanifold: Vec<(u32, Vec<usize>)>,
}

/// Edge checks (manifold, orientation) and connectivity of `faces` over `nv` vertices.
/// Errors carry the ids of `faces`/vertices as given; `face_id` maps face positions to the ids
/// to report.
pub(super) fn analyze(
    faces: &[[u32; 3]],
    vertices: &[[f64; 3]],
    face_id: &[u32],
) -> Result<Analysis, ValidationError> {
    let nf = faces.len();
    let nv = vertices.len();
    let mut edge_length_sum = 0.0;
    // Half-edges (min, max, face, local k): from faces[f][k] to faces[f][(k+1)%3].
    let mut half: Vec<(u32, u32, u32, u8)> = Vec::with_capacity(3 * nf);
    for (f, t) in faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            half.push((a.min(b), a.max(b), f as u32, k as u8));
        }
    }
    half.sort_unstable();
    let corner = |f: u32, k: usize| 3 * f + (k % 3) as u32;
    let mut corners = UnionFind::new(3 * nf);
    let mut comps = UnionFind::new(nf);
    let mut edges = 0usize;
    let mut boundary: Vec<(u32, u8)> = Vec::new();
    let mut i = 0;
    while i < half.len() {
        let mut j = i;
        while j < half.len() && half[j].0 == half[i].0 && half[j].1 == half[i].1 {
            j += 1;
        }
        edges += 1;
        let (a, b) = (half[i].0, half[i].1);
        edge_length_sum += norm(sub(vertices[a as usize], vertices[b as usize]));
        match j - i {
            1 => boundary.push((half[i].2, half[i].3)),
            2 => {
                let (f, k) = (half[i].2, half[i].3 as usize);
                let (g, l) = (half[i + 1].2, half[i + 1].3 as usize);
                let fwd = |f: u32, k: usize| faces[f as usize][k] == a;
                if fwd(f, k) == fwd(g, l) {
                    return Err(ValidationError::InconsistentOrientation {
                        a,
                        b,
                        face_a: face_id[f as usize] as usize,
                        face_b: face_id[g as usize] as usize,
                    });
                }
                // f runs x -> y at corners (k, k+1); g runs y -> x at corners (l, l+1).
                corners.union(corner(f, k), corner(g, l + 1));
                corners.union(corner(f, k + 1), corner(g, l));
                comps.union(f, g);
            }
            n => {
                let mut fs: Vec<usize> = half[i..j]
                    .iter()
                    .map(|h| face_id[h.2 as usize] as usize)
                    .collect();
                fs.sort_unstable();
                return Err(ValidationError::NonManifoldEdge {
                    a,
                    b,
                    count: n,
                    faces: fs,
                });
            }
        }
        i = j;
    }
    // Components numbered by first face.
    let mut comp_of_root = vec![u32::MAX; nf];
    let mut face_comp = vec![0u32; nf];
    let mut n_comp = 0usize;
    for (f, fc) in face_comp.iter_mut().enumerate() {
        let r = comps.find(f as u32) as usize;
        if comp_of_root[r] == u32::MAX {
            comp_of_root[r] = n_comp as u32;
            n_comp += 1;
        }
        *fc = comp_of_root[r];
    }
    // Fans: distinct corner roots per vertex.
    let mut comp_fans = vec![0i64; n_comp];
    let mut first_root = vec![u32::MAX; nv];
    let mut multi: Vec<u32> = Vec::new();
    let mut root_seen = vec![false; 3 * nf];
    for (f, t) in faces.iter().enumerate() {
        for (k, &v) in t.iter().enumerate() {
            let r = corners.find(corner(f as u32, k));
            if !root_seen[r as usize] {
                root_seen[r as usize] = true;
                comp_fans[face_comp[f] as usize] += 1;
                let v = v as usize;
                if first_root[v] == u32::MAX {
                    first_root[v] = r;
                } else if first_root[v] != u32::MAX - 1 {
                    multi.push(v as u32);
                    first_root[v] = u32::MAX - 1; // marked non-manifold
                }
            }
        }
    }
    let mut nonmanifold: Vec<(u32, Vec<usize>)> = Vec::new();
    if !multi.is_empty() {
        multi.sort_unstable();
        let set: HashSet<u32> = multi.iter().copied().collect();
        let mut per: std::collections::HashMap<u32, Vec<(u32, usize)>> = Default::default();
        for (f, t) in faces.iter().enumerate() {
            for (k, &v) in t.iter().enumerate() {
                if set.contains(&v) {
                    let r = corners.find(corner(f as u32, k));
                    let e = per.entry(v).or_default();
                    if !e.iter().any(|x| x.0 == r) {
                        e.push((r, face_id[f] as usize));
                    }
                }
            }
        }
        for v in multi {
            let fs = per.remove(&v).unwrap_or_default();
            nonmanifold.push((v, fs.into_iter().map(|x| x.1).collect()));
        }
    }
    // Edges per component.
    let mut comp_edges = vec![0i64; n_comp];
    let mut i = 0;
    while i < half.len() {
        let mut j = i;
        while j < half.len() && half[j].0 == half[i].0 && half[j].1 == half[i].1 {
            j += 1;
        }
        comp_edges[face_comp[half[i].2 as usize] as usize] += 1;
        i = j;
    }
    // Boundary loops: boundary half-edges join the fans (split vertices) at their two ends.
    let mut loops = UnionFind::new(3 * nf);
    for &(f, k) in &boundary {
        let a = corners.find(corner(f, k as usize));
        let b = corners.find(corner(f, k as usize + 1));
        loops.union(a, b);
    }
    let mut comp_loops = vec![0i64; n_comp];
    let mut loop_seen = HashSet::new();
    for &(f, k) in &boundary {
        let r = loops.find(corners.find(corner(f, k as usize)));
        if loop_seen.insert(r) {
            comp_loops[face_comp[f as usize] as usize] += 1;
        }
    }
    Ok(Analysis {
        edges,
        edge_length_sum,
        boundary_edges: boundary.len(),
        face_comp,
        n_comp,
        comp_fans,
        comp_edges,
        comp_loops,
        nonmanifold,
    })
}
