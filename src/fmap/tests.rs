//! Mathematical facts about functional maps, on generated meshes (dense reference eigensolver).

use super::*;
use crate::descriptors::DescriptorError;
use crate::mesh::{Mesh, SurfacePoint, generate};
use crate::spectral::{EigenOptions, compute_eigenbasis};
use faer::Mat;

pub(crate) fn basis(m: &Mesh, k: usize) -> Eigenbasis {
    compute_eigenbasis(m, k, &EigenOptions::default(), &CancelToken::never()).unwrap()
}

/// Bent capsule: no continuous symmetry (only the y-mirror), so a mostly simple spectrum.
pub(crate) fn bent_capsule() -> Mesh {
    generate::bend_along_x(&generate::capsule(0.3, 1.0, 16, 16, 5), 3.0)
}

/// Deterministic pseudo-random permutation of 0..n.
pub(crate) fn permutation(n: usize, seed: u64) -> Vec<u32> {
    let mut p: Vec<u32> = (0..n as u32).collect();
    let mut rng = crate::linalg::Rng::lcg(seed);
    for i in (1..n).rev() {
        let j = ((rng.next_u64() >> 33) as usize) % (i + 1);
        p.swap(i, j);
    }
    p
}

/// The copy of `m` whose vertex `perm[i]` is `m`'s vertex i.
pub(crate) fn permuted(m: &Mesh, perm: &[u32]) -> Mesh {
    let mut v = vec![[0.0; 3]; m.n_vertices()];
    for (i, &p) in perm.iter().enumerate() {
        v[p as usize] = m.vertices[i];
    }
    let f = m
        .faces
        .iter()
        .map(|f| f.map(|x| perm[x as usize]))
        .collect();
    Mesh::new(v, f)
}

/// Largest k <= k_max at which the spectrum has a relative gap > 1e-3 (so no eigenspace is cut).
pub(crate) fn k_at_gap(evals: &[f64], k_max: usize) -> usize {
    (2..=k_max.min(evals.len() - 1))
        .rev()
        .find(|&k| evals[k] - evals[k - 1] > 1e-3 * evals[k])
        .unwrap()
}

fn max_abs(m: &Mat<f64>) -> f64 {
    let mut x = 0.0f64;
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            x = x.max(m[(i, j)].abs());
        }
    }
    x
}

fn orthogonality_defect(c: &Mat<f64>) -> f64 {
    let ctc = c.transpose() * c;
    max_abs(&(ctc - Mat::<f64>::identity(c.ncols(), c.ncols())))
}

#[test]
fn identity_map_gives_identity_matrix() {
    let m = bent_capsule();
    let b = basis(&m, 30);
    let id: Vec<u32> = (0..m.n_vertices() as u32).collect();
    let c = pointmap_to_fmap(&id, &b, &b, 30, 20).unwrap();
    let i = Mat::<f64>::identity(30, 20);
    assert!(max_abs(&(&c - &i)) < 1e-10);
    // And as surface points (one-hot barycentrics).
    let topo = crate::mesh::Topology::new(&m);
    let pts: Vec<SurfacePoint> = (0..m.n_vertices() as u32)
        .map(|v| SurfacePoint::at_vertex(&m, &topo.vertex_faces, v).unwrap())
        .collect();
    let c2 = surface_map_to_fmap(&pts, &m, &b, &b, 30, 20).unwrap();
    assert!(max_abs(&(&c2 - &i)) < 1e-10);
}

/// Where the ray from the origin through `y` crosses the (star-shaped) mesh.
fn locate_radial(m: &Mesh, y: [f64; 3]) -> SurfacePoint {
    use crate::mesh::{cross, dot, sub};
    for f in 0..m.n_faces() {
        let [a, b, c] = m.face_points(f);
        // y t = a + u (b - a) + v (c - a)
        let (e1, e2) = (sub(b, a), sub(c, a));
        let pv = cross(y, e2);
        let det = dot(e1, pv);
        if det.abs() < 1e-15 {
            continue;
        }
        let tv = sub([0.0; 3], a);
        let u = dot(tv, pv) / det;
        let qv = cross(tv, e1);
        let v = dot(y, qv) / det;
        let t = dot(e2, qv) / det;
        if t > 0.0 && u >= -1e-12 && v >= -1e-12 && u + v <= 1.0 + 1e-12 {
            return SurfacePoint {
                face: f as u32,
                bary: [1.0 - u - v, u, v],
            };
        }
    }
    panic!("ray not found")
}

/// (largest |C_ij| across eigenspaces, |C^T C - I|) of the rotation map on an icosphere.
fn sphere_rotation_defects(subdiv: usize) -> (f64, f64, Mat<f64>) {
    // Spherical harmonics of degree l span eigenspaces of dimension 2l + 1: l <= 3 gives 16.
    let m = generate::icosphere(subdiv);
    let b = basis(&m, 16);
    let r = generate::rotation([0.3, -0.5, 0.8], 0.7);
    let pts: Vec<SurfacePoint> = m
        .vertices
        .iter()
        .map(|p| {
            let y = [0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2]);
            locate_radial(&m, y)
        })
        .collect();
    let c = surface_map_to_fmap(&pts, &m, &b, &b, 16, 16).unwrap();
    let degree = |i: usize| (0..4).find(|&l| i < (l + 1) * (l + 1)).unwrap();
    let mut off = 0.0f64;
    for i in 0..16 {
        for j in 0..16 {
            if degree(i) != degree(j) {
                off = off.max(c[(i, j)].abs());
            }
        }
    }
    (off, orthogonality_defect(&c), c)
}

#[test]
fn sphere_rotation_is_orthogonal_and_block_diagonal_by_eigenspace() {
    let (off2, orth2, _) = sphere_rotation_defects(2);
    let (off3, orth3, c) = sphere_rotation_defects(3);
    // Discretisation error only: small, and shrinking (second order) under refinement.
    assert!(off3 < 5e-3, "largest entry across eigenspaces {off3}");
    assert!(orth3 < 0.05, "C^T C - I = {orth3}");
    assert!(
        off3 < 0.5 * off2 && orth3 < 0.5 * orth2,
        "{off2} -> {off3}, {orth2} -> {orth3}"
    );
    // Not trivially the identity: the rotation mixes each eigenspace.
    let diag_mass: f64 = (1..16).map(|i| c[(i, i)].powi(2)).sum();
    assert!(diag_mass < 14.0, "diagonal carries {diag_mass} of 15");
}

#[test]
fn permuted_copy_gives_orthogonal_map_that_maps_back_exactly() {
    let n_mesh = bent_capsule();
    let perm = permutation(n_mesh.n_vertices(), 3);
    let m_mesh = permuted(&n_mesh, &perm);
    let bn = basis(&n_mesh, 41);
    let bm = basis(&m_mesh, 41);
    let k = k_at_gap(&bn.evals, 40);
    assert!(k >= 30, "k = {k}");
    let c = pointmap_to_fmap(&perm, &bn, &bm, k, k).unwrap();
    assert!(orthogonality_defect(&c) < 1e-8);
    // Phi_N C = P_T Phi_M: the pulled-back basis lies in the span of Phi_N.
    for p in (0..n_mesh.n_vertices()).step_by(17) {
        for j in 0..k {
            let lhs: f64 = (0..k).map(|i| bn.evecs[(p, i)] * c[(i, j)]).sum();
            assert!((lhs - bm.evecs[(perm[p] as usize, j)]).abs() < 1e-8);
        }
    }
    let back = nn_vertex_map(c.as_ref(), &bn, &bm).unwrap();
    assert_eq!(back, perm);
}

#[test]
fn nn_of_ground_truth_map_recovers_bent_correspondence() {
    // Source: straight capsule; target: the same connectivity bent (GT = identity).
    let n_mesh = generate::capsule(0.3, 1.0, 16, 16, 5);
    let m_mesh = bent_capsule();
    let bn = basis(&n_mesh, 60);
    let bm = basis(&m_mesh, 60);
    let id: Vec<u32> = (0..n_mesh.n_vertices() as u32).collect();
    let c = pointmap_to_fmap(&id, &bn, &bm, 60, 60).unwrap();
    let map = nn_vertex_map(c.as_ref(), &bn, &bm).unwrap();
    let exact = map
        .iter()
        .enumerate()
        .filter(|&(i, &q)| i as u32 == q)
        .count();
    let frac = exact as f64 / map.len() as f64;
    // Every error is at most one ring away, and most vertices are exact.
    let nb = crate::descriptors::saliency::vertex_neighbours(n_mesh.n_vertices(), &n_mesh.faces);
    for (i, &q) in map.iter().enumerate() {
        assert!(q as usize == i || nb[i].contains(&q), "vertex {i} -> {q}");
    }
    assert!(frac > 0.9, "exact fraction {frac}");
}

#[test]
fn descriptor_fit_on_identical_meshes_is_identity_and_on_a_permuted_copy_is_ground_truth() {
    // An asymmetric shape: on a symmetric one, descriptors (all symmetric functions) have no
    // component on antisymmetric eigenfunctions and those rows of C are left at zero.
    let m = lumpy(2);
    let b = basis(&m, 41);
    let k = k_at_gap(&b.evals, 40);
    let b = b.truncated(k);
    let opts = FmapOptions::default();
    let (c, info) =
        descriptor_functional_map(&m, &b, &m, &b, &opts, &CancelToken::never()).unwrap();
    assert_eq!(info.estimate.descriptors, 310);
    let i = Mat::<f64>::identity(k, k);
    assert!(
        max_abs(&(&c - &i)) < 1e-6,
        "|C - I| = {}",
        max_abs(&(&c - &i))
    );
    // Rectangular: k_N = 10 < k_M = 14 gives [I 0].
    let o2 = FmapOptions {
        k_source: Some(10),
        k_target: Some(14),
        ..FmapOptions::default()
    };
    let (c2, _) = descriptor_functional_map(&m, &b, &m, &b, &o2, &CancelToken::never()).unwrap();
    assert_eq!((c2.nrows(), c2.ncols()), (10, 14));
    assert!(max_abs(&(&c2 - Mat::<f64>::identity(10, 14))) < 1e-6);
    // A permuted copy with its own basis: the fit returns the ground-truth C_T.
    let perm = permutation(m.n_vertices(), 11);
    let mp = permuted(&m, &perm);
    let bp = basis(&mp, k);
    let (cf, _) =
        descriptor_functional_map(&m, &b, &mp, &bp, &opts, &CancelToken::never()).unwrap();
    let ct = pointmap_to_fmap(&perm, &b, &bp, k, k).unwrap();
    assert!(
        max_abs(&(&cf - &ct)) < 1e-4,
        "|C_fit - C_T| = {}",
        max_abs(&(&cf - &ct))
    );
}

#[test]
fn zoomout_recovers_a_permutation_from_a_noisy_small_block() {
    // Target: a permuted, non-isometrically stretched copy (x scaled by 1.1) of the source.
    let n_mesh = lumpy(3);
    let mut stretched = n_mesh.clone();
    for p in &mut stretched.vertices {
        p[0] *= 1.1;
    }
    let perm = permutation(n_mesh.n_vertices(), 5);
    let m_mesh = permuted(&stretched, &perm);
    let bn = basis(&n_mesh, 41);
    let bm = basis(&m_mesh, 41);
    let k = k_at_gap(&bn.evals, 40);
    let c = pointmap_to_fmap(&perm, &bn, &bm, k, k).unwrap();
    let count = |map: &[u32]| map.iter().zip(&perm).filter(|(a, b)| a == b).count();
    let k0 = 10;
    let mut rng = crate::linalg::Rng::lcg(1);
    let c0 = Mat::from_fn(k0, k0, |i, j| c[(i, j)] + 0.2 * (rng.uniform() - 0.5));
    let before = count(&nn_vertex_map(c0.as_ref(), &bn, &bm).unwrap());
    let opts = ZoomOutOptions {
        k0,
        k_final: Some((k, k)),
        step: 1,
    };
    let z = zoomout(c0.as_ref(), &bn, &bm, &opts).unwrap();
    assert_eq!((z.c.nrows(), z.c.ncols()), (k, k));
    assert_eq!(z.iterations, k - k0 + 1);
    let after = count(&z.map);
    let n = perm.len();
    assert!(
        before < n * 8 / 10,
        "noisy k0 block already exact on {before}/{n}"
    );
    assert!(
        after == n,
        "ZoomOut exact on {after}/{n} (NN of the k0 block: {before})"
    );
}

#[test]
fn sampled_zoomout_on_half_the_vertices_recovers_the_permutation_as_the_full_one() {
    let n_mesh = lumpy(3);
    let mut stretched = n_mesh.clone();
    for p in &mut stretched.vertices {
        p[0] *= 1.1;
    }
    let perm = permutation(n_mesh.n_vertices(), 5);
    let m_mesh = permuted(&stretched, &perm);
    let (bn, bm) = (basis(&n_mesh, 41), basis(&m_mesh, 41));
    let k = k_at_gap(&bn.evals, 40);
    let c = pointmap_to_fmap(&perm, &bn, &bm, k, k).unwrap();
    let k0 = 10;
    let c0 = c.submatrix(0, 0, k0, k0).to_owned()
        + Mat::from_fn(k0, k0, |i, j| 0.05 * (((7 * i + 3 * j) % 5) as f64 - 2.0));
    let opts = ZoomOutOptions {
        k0,
        k_final: Some((k, k)),
        step: 2,
    };
    let n = perm.len();
    // Half the vertices: 8 samples per basis function (the pipeline uses 3000 for k = 150).
    let samples = ZoomOutSamples::farthest(&n_mesh, &m_mesh, n / 2);
    assert_eq!(samples.source.len(), n / 2);
    let z = zoomout_sampled(c0.as_ref(), &bn, &bm, &samples, &opts).unwrap();
    assert_eq!(z.map.len(), n);
    // Against the full ZoomOut from the same block: mean distance on the target of each map's
    // image to the true one.
    let full = zoomout(c0.as_ref(), &bn, &bm, &opts).unwrap();
    let err = |map: &[u32]| {
        map.iter()
            .zip(&perm)
            .map(|(&a, &b)| {
                let (p, q) = (m_mesh.vertices[a as usize], m_mesh.vertices[b as usize]);
                crate::mesh::norm(crate::mesh::sub(p, q))
            })
            .sum::<f64>()
            / n as f64
    };
    let right = z.map.iter().zip(&perm).filter(|(a, b)| a == b).count();
    let (e_s, e_f) = (err(&z.map), err(&full.map));
    eprintln!("sampled: exact {right}/{n}, mean error {e_s:.4}; full: {e_f:.4}");
    assert_eq!(e_f, 0.0);
    assert!(
        right == n,
        "sampled ZoomOut exact on {right}/{n}, mean error {e_s}"
    );
    // Too few samples for the final size is an error, not a singular solve.
    let few = ZoomOutSamples::farthest(&n_mesh, &m_mesh, k / 2);
    assert!(zoomout_sampled(c0.as_ref(), &bn, &bm, &few, &opts).is_err());
}

#[test]
fn farthest_point_samples_are_distinct_and_spread() {
    let m = generate::icosphere(3);
    let s = m.farthest_point_samples(40);
    let mut u = s.clone();
    u.sort();
    u.dedup();
    assert_eq!(u.len(), 40);
    // Independent check of the spread: every vertex is within the covering radius, and that
    // radius is below twice the mean spacing of 40 points on the unit sphere.
    let d = |a: [f64; 3], b: [f64; 3]| crate::mesh::norm(crate::mesh::sub(a, b));
    let cover = m
        .vertices
        .iter()
        .map(|&v| {
            s.iter()
                .map(|&i| d(v, m.vertices[i as usize]))
                .fold(f64::INFINITY, f64::min)
        })
        .fold(0.0, f64::max);
    let spacing = (4.0 * std::f64::consts::PI / 40.0).sqrt();
    assert!(cover < 2.0 * spacing, "cover {cover} spacing {spacing}");
    assert_eq!(m.farthest_point_samples(10_000).len(), m.n_vertices());
}

#[test]
fn conversions_refuse_bad_maps() {
    let m = generate::icosphere(1);
    let b = basis(&m, 5);
    let mut map: Vec<u32> = (0..m.n_vertices() as u32).collect();
    map[3] = 999;
    assert!(matches!(
        pointmap_to_fmap(&map, &b, &b, 5, 5),
        Err(FmapError::VertexOutOfRange {
            source_vertex: 3,
            ..
        })
    ));
    assert!(matches!(
        pointmap_to_fmap(&map[..4], &b, &b, 5, 5),
        Err(FmapError::MapLength { .. })
    ));
    assert!(matches!(
        pointmap_to_fmap(&map, &b, &b, 6, 5),
        Err(FmapError::BasisSize { .. })
    ));
    let pts = vec![
        SurfacePoint {
            face: 10_000,
            bary: [1.0, 0.0, 0.0]
        };
        m.n_vertices()
    ];
    assert!(matches!(
        surface_map_to_fmap(&pts, &m, &b, &b, 5, 5),
        Err(FmapError::FaceOutOfRange { .. })
    ));
}

/// An asymmetric genus-0 shape: icosphere with a smooth, symmetry-free radial bump field.
pub(crate) fn lumpy(subdiv: usize) -> Mesh {
    let mut m = generate::icosphere(subdiv);
    for p in &mut m.vertices {
        let [x, y, z] = *p;
        let r = 1.0
            + 0.25 * x
            + 0.15 * (2.0 * y + 0.5).sin() * z
            + 0.1 * (3.0 * z - x).cos()
            + 0.12 * x * y;
        *p = [r * x * 1.3, r * y, r * z * 0.8];
    }
    m
}

#[test]
fn a_raised_cancel_flag_stops_descriptors_and_fit() {
    use crate::cancel::CancelToken;
    let m = bent_capsule();
    let b = basis(&m, 12);
    let stop = CancelToken::new();
    stop.cancel();
    let r = super::descriptor_functional_map(&m, &b, &m, &b, &FmapOptions::default(), &stop);
    assert!(r.as_ref().is_err_and(|e| e.is_canceled()), "{:?}", r.err());
    let d = crate::descriptors::compute_descriptors(&m, &b, &Default::default(), &stop);
    assert!(matches!(d, Err(DescriptorError::Canceled(_))));
    let a = Mat::<f64>::identity(12, 30);
    let e = super::estimate(
        a.as_ref(),
        a.as_ref(),
        &b.evals,
        &b.evals,
        &EstimateOptions::default(),
        &stop,
    );
    assert!(matches!(e, Err(FmapError::Canceled(_))));
    // The same calls without the flag succeed.
    let go = CancelToken::never();
    assert!(super::descriptor_functional_map(&m, &b, &m, &b, &FmapOptions::default(), &go).is_ok());
}
