//! The inverse of a surface map: BIM run from the target to the source, turned into a T0
//! candidate from the source to the target (`BimSelection::Reverse`, issue 13).
//!
//! BIM is not symmetric: its samples, feature triplets and candidate pruning are taken on the
//! source. Run the other way it sees other candidates: on SCAPE mesh033 -> mesh064 every
//! forward selection turns the upper body against the legs (ground-truth chord error
//! 0.159-0.162) and the reverse run's map inverted has 0.069 (docs/results/guide_choice.md).
//!
//! Given `R : M -> N` as one surface point of N per vertex of M, each face `(a, b, c)` of M has
//! the image triangle `(R(a), R(b), R(c))` in R^3. The inverse at a vertex `x_v` of N is the
//! point of M, in barycentric weights of the face `f`, of the image triangle nearest to `x_v`:
//! `T(v) = (f, bary)` with `bary` the closest point of `x_v` on `f`'s image. The search covers
//! the faces around (two rings) the vertex of M whose image is nearest to `x_v`. Where `R` is a
//! continuous bijection whose image triangles cover N, `T` is its piecewise-linear inverse (up
//! to the chords of N's curvature inside an image triangle); where `R` folds, `T` takes one of
//! the overlapping sheets.

use super::BimError;
use crate::fmap::convert::nearest_rows;
use crate::mesh::{Mesh, SurfacePoint, VertexAdjacency};
use crate::refine::project::closest_on_triangle;
use faer::Mat;
use rayon::prelude::*;

/// `T : N -> M` (one surface point of `target` per vertex of `source`) from
/// `target_to_source : M -> N` (one surface point of `source` per vertex of `target`); module
/// doc. Errors name an entry of `target_to_source` that does not fit the meshes.
pub fn invert_map(
    source: &Mesh,
    target: &Mesh,
    target_to_source: &[SurfacePoint],
) -> Result<Vec<SurfacePoint>, BimError> {
    let n_m = target.n_vertices();
    if target_to_source.len() != n_m {
        return Err(BimError::Numerical(format!(
            "reverse map: {} entries for a target of {n_m} vertices",
            target_to_source.len()
        )));
    }
    if let Some((u, p)) = target_to_source
        .iter()
        .enumerate()
        .find(|(_, p)| p.face as usize >= source.n_faces())
    {
        return Err(BimError::Numerical(format!(
            "reverse map: entry {u} is on face {}, but the source has {} faces",
            p.face,
            source.n_faces()
        )));
    }
    let image: Vec<[f64; 3]> = target_to_source
        .iter()
        .map(|p| p.position(source))
        .collect();
    let mut vertex_faces: Vec<Vec<u32>> = vec![Vec::new(); n_m];
    for (f, t) in target.faces.iter().enumerate() {
        for &u in t {
            vertex_faces[u as usize].push(f as u32);
        }
    }
    let adjacency = VertexAdjacency::new(n_m, &target.faces);
    let to_mat = |pts: &[[f64; 3]]| Mat::from_fn(pts.len(), 3, |i, j| pts[i][j]);
    let nearest = nearest_rows(to_mat(&source.vertices).as_ref(), to_mat(&image).as_ref());
    source
        .vertices
        .par_iter()
        .zip(nearest.par_iter())
        .enumerate()
        .map(|(v, (&x, &u))| {
            let u = u as usize;
            let mut best: Option<(f64, SurfacePoint)> = None;
            let mut consider = |f: u32| {
                let [a, b, c] = target.faces[f as usize];
                let (bary, d2) = closest_on_triangle(
                    &x,
                    &image[a as usize],
                    &image[b as usize],
                    &image[c as usize],
                );
                // A degenerate image triangle (two corners on one point) can give NaN weights.
                let finite = d2.is_finite() && bary.iter().all(|b| b.is_finite());
                if finite && best.as_ref().is_none_or(|(bd, _)| d2 < *bd) {
                    best = Some((d2, SurfacePoint { face: f, bary }));
                }
            };
            for &f in &vertex_faces[u] {
                consider(f);
            }
            for &w in adjacency.of(u) {
                for &f in &vertex_faces[w as usize] {
                    consider(f);
                }
            }
            // Every image triangle around u degenerate: u itself.
            let at_u = || {
                let f = *vertex_faces[u].first()?;
                let c = target.faces[f as usize]
                    .iter()
                    .position(|&w| w as usize == u)?;
                let mut bary = [0.0; 3];
                bary[c] = 1.0;
                Some(SurfacePoint { face: f, bary })
            };
            best.map(|(_, p)| p).or_else(at_u).ok_or_else(|| {
                BimError::Numerical(format!(
                    "reverse map: source vertex {v}: the nearest image, of target vertex {u}, \
                     belongs to no face"
                ))
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;

    /// The map `u -> vertex perm[u]` of `mesh` onto its copy with vertices permuted.
    fn permuted(mesh: &Mesh, perm: &[usize]) -> Mesh {
        let mut vertices = vec![[0.0; 3]; mesh.n_vertices()];
        for (u, &p) in perm.iter().enumerate() {
            vertices[p] = mesh.vertices[u];
        }
        let faces = mesh
            .faces
            .iter()
            .map(|f| f.map(|u| perm[u as usize] as u32))
            .collect();
        Mesh::new(vertices, faces)
    }

    #[test]
    fn the_inverse_of_a_vertex_permutation_is_the_inverse_permutation() {
        let n_mesh = generate::icosphere(2);
        let n = n_mesh.n_vertices();
        // a fixed shuffle: multiplication by a unit mod n
        let perm: Vec<usize> = (0..n).map(|u| (u * 7 + 3) % n).collect();
        assert_ne!(n % 7, 0);
        let m_mesh = permuted(&n_mesh, &perm);
        // R : M -> N, M's vertex perm[u] sits where N's vertex u does
        let mut vertex_faces = vec![Vec::new(); n];
        for (f, t) in n_mesh.faces.iter().enumerate() {
            for &u in t {
                vertex_faces[u as usize].push(f as u32);
            }
        }
        let mut r = vec![None; n];
        for (u, &p) in perm.iter().enumerate() {
            r[p] = SurfacePoint::at_vertex(&n_mesh, &vertex_faces, u as u32);
        }
        let r: Vec<SurfacePoint> = r.into_iter().map(|p| p.unwrap()).collect();
        let t = invert_map(&n_mesh, &m_mesh, &r).unwrap();
        for (v, p) in t.iter().enumerate() {
            let x = p.position(&m_mesh);
            let d = crate::mesh::norm(crate::mesh::sub(x, m_mesh.vertices[perm[v]]));
            assert!(d < 1e-12, "vertex {v}: {d}");
        }
    }

    /// Where the ray from the origin through `y` crosses a face of `mesh` (a star-shaped
    /// closed mesh about the origin), as a surface point.
    fn radial_projection(mesh: &Mesh, y: [f64; 3]) -> SurfacePoint {
        use crate::mesh::{cross, dot, sub};
        for (f, t) in mesh.faces.iter().enumerate() {
            let [a, b, c] = t.map(|u| mesh.vertices[u as usize]);
            // Möller-Trumbore: the ray 0 + s y meets a + v (b - a) + w (c - a).
            let (e1, e2) = (sub(b, a), sub(c, a));
            let h = cross(y, e2);
            let det = dot(e1, h);
            if det.abs() < 1e-15 {
                continue;
            }
            let o = [-a[0], -a[1], -a[2]];
            let v = dot(o, h) / det;
            let q = cross(o, e1);
            let w = dot(y, q) / det;
            let s = dot(e2, q) / det;
            let eps = 1e-12;
            if s > 0.0 && v >= -eps && w >= -eps && v + w <= 1.0 + eps {
                return SurfacePoint {
                    face: f as u32,
                    bary: [1.0 - v - w, v, w],
                };
            }
        }
        panic!("no face on the ray through {y:?}");
    }

    #[test]
    fn the_inverse_of_a_radial_projection_is_the_radial_projection_back() {
        // N: a coarse sphere; M: a finer one, rescaled and turned; R : M -> N the radial projection (a smooth bijection), whose inverse is
        // the radial projection of N onto M.
        let n_mesh = generate::icosphere(2);
        // turned so that no vertex of N lies on a ray through a vertex of M
        let m_mesh = generate::icosphere(3).transformed(
            generate::rotation([0.3, 0.5, 0.8], 0.37),
            1.3,
            [0.0; 3],
        );
        let r: Vec<SurfacePoint> = m_mesh
            .vertices
            .iter()
            .map(|&y| radial_projection(&n_mesh, y))
            .collect();
        let t = invert_map(&n_mesh, &m_mesh, &r).unwrap();
        let mut worst: f64 = 0.0;
        for (v, p) in t.iter().enumerate() {
            assert!(p.bary.iter().all(|&b| (-1e-12..=1.0 + 1e-12).contains(&b)));
            let x = p.position(&m_mesh);
            let want = radial_projection(&m_mesh, n_mesh.vertices[v]).position(&m_mesh);
            worst = worst.max(crate::mesh::norm(crate::mesh::sub(x, want)));
        }
        // M's edges are ~0.2 long; the piecewise-linear inverse is off by second-order chord
        // effects only (measured: 1.5e-3; a wrong face would be off by an edge length).
        assert!(worst < 5e-3, "worst {worst}");
    }

    #[test]
    fn a_collapsed_reverse_map_gives_finite_points() {
        // Every vertex of M onto one corner of N: all image triangles are degenerate.
        let m = generate::icosphere(1);
        let r = vec![
            SurfacePoint {
                face: 3,
                bary: [0.0, 1.0, 0.0],
            };
            m.n_vertices()
        ];
        let t = invert_map(&m, &m, &r).unwrap();
        assert_eq!(t.len(), m.n_vertices());
        for p in &t {
            assert!(p.bary.iter().all(|b| b.is_finite()));
            assert!((p.bary.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn entries_that_do_not_fit_are_named() {
        let m = generate::icosphere(1);
        let p = SurfacePoint {
            face: 0,
            bary: [1.0, 0.0, 0.0],
        };
        let short = vec![p; m.n_vertices() - 1];
        let e = invert_map(&m, &m, &short).unwrap_err().to_string();
        assert!(e.contains("41 entries for a target of 42 vertices"), "{e}");
        let mut bad = vec![p; m.n_vertices()];
        bad[5].face = 10_000;
        let e = invert_map(&m, &m, &bad).unwrap_err().to_string();
        assert!(e.contains("entry 5 is on face 10000"), "{e}");
    }
}
