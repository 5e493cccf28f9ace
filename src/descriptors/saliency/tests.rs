use super::*;

#[test]
fn grid_finds_exactly_the_points_within_radius() {
    // Pseudo-random points; compare the grid's candidate set with brute force.
    let mut rng = crate::linalg::Rng::lcg(12345);
    let mut rnd = || rng.uniform();
    let pts: Vec<[f64; 3]> = (0..500)
        .map(|_| [rnd(), 2.0 * rnd(), 0.5 * rnd()])
        .collect();
    let r = 0.15;
    let g = Grid::new(&pts, r);
    for (i, p) in pts.iter().enumerate().step_by(7) {
        let mut near = Vec::new();
        g.for_each_near(*p, |j| {
            let q = pts[j];
            if (0..3).map(|d| (q[d] - p[d]).powi(2)).sum::<f64>() < r * r {
                near.push(j)
            }
        });
        near.sort_unstable();
        let brute: Vec<usize> = (0..pts.len())
            .filter(|&j| (0..3).map(|d| (pts[j][d] - p[d]).powi(2)).sum::<f64>() < r * r)
            .collect();
        assert_eq!(near, brute, "point {i}");
    }
}

#[test]
fn exp_neg2_matches_libm_on_its_domain() {
    let mut worst = 0.0f64;
    for i in 0..=20000 {
        let x = -2.0 * i as f64 / 20000.0;
        let r = (exp_neg2(x) - x.exp()).abs() / x.exp();
        worst = worst.max(r);
    }
    assert!(worst < 4e-15, "worst relative error {worst}");
}

/// Lee et al.'s formula evaluated directly: all pairs, libm exp, one Gaussian per
/// (level, fine/coarse), in vertex order.
fn reference_averages(pos: &[[f64; 3]], val: &[f64], g: f64) -> Vec<f64> {
    (0..pos.len())
        .map(|v| {
            let (mut num, mut den) = (0.0, 0.0);
            for u in 0..pos.len() {
                let d2: f64 = (0..3).map(|d| (pos[u][d] - pos[v][d]).powi(2)).sum();
                if d2 < 4.0 * g * g {
                    let w = (-d2 / (2.0 * g * g)).exp();
                    num += w * val[u];
                    den += w;
                }
            }
            num / den
        })
        .collect()
}

/// `|G(σ) - G(2σ)|` per vertex by the direct formula (one saliency level before scaling).
fn raw_level(vertices: &[[f64; 3]], values: &[f64], sigma: f64) -> Vec<f64> {
    let fine = reference_averages(vertices, values, sigma);
    let coarse = reference_averages(vertices, values, 2.0 * sigma);
    fine.iter()
        .zip(&coarse)
        .map(|(a, b)| (a - b).abs())
        .collect()
}

#[test]
fn saliency_levels_match_the_direct_formula() {
    // Jittered capsule (no symmetry, so no ties among local maxima) with a bumpy "curvature".
    let mut m = crate::mesh::generate::capsule(0.3, 1.0, 16, 16, 5);
    for (i, p) in m.vertices.iter_mut().enumerate() {
        let t = i as f64;
        p[0] += 0.004 * (1.7 * t).sin();
        p[1] += 0.004 * (2.3 * t).cos();
        p[2] += 0.004 * (0.9 * t).sin();
    }
    let val: Vec<f64> = m
        .vertices
        .iter()
        .map(|p| (3.0 * p[0]).sin() + p[1] * p[2] + 0.3 * (7.0 * p[2]).cos())
        .collect();
    let nb = vertex_neighbours(m.n_vertices(), &m.faces);
    // Scales where sigma_i and 2 sigma_j coincide (0.1 = 2 x 0.05), as in the default.
    let sigmas = [0.05, 0.075, 0.1];
    let go = CancelToken::never();
    let s = saliency(&m.vertices, &val, &nb, &sigmas, 1e-10, &go).unwrap();
    for (i, &sg) in sigmas.iter().enumerate() {
        let raw = raw_level(&m.vertices, &val, sg);
        let lo = raw.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = raw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        for (v, r) in raw.iter().enumerate() {
            let want = (r - lo) / (hi - lo);
            assert!(
                (s.levels[i][v] - want).abs() < 1e-12,
                "level {i} vertex {v}: {} vs {want}",
                s.levels[i][v]
            );
        }
    }
    assert!(s.combined.iter().all(|x| x.is_finite()));
    assert!(s.combined.iter().any(|&x| x > 0.0));
    // The reference kernel gives the same saliency (no degenerate level here).
    let r = saliency_reference(&m.vertices, &val, &nb, &sigmas, 1e-10, &go).unwrap();
    for (a, b) in s.levels.iter().flatten().zip(r.levels.iter().flatten()) {
        assert!((a - b).abs() < 1e-12);
    }
    for (a, b) in s.combined.iter().zip(&r.combined) {
        assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()));
    }
}

#[test]
fn constant_curvature_has_zero_saliency_and_a_bump_is_salient() {
    let m = crate::mesh::generate::icosphere(3);
    let nb = vertex_neighbours(m.n_vertices(), &m.faces);
    let go = CancelToken::never();
    let ones = vec![1.0; m.n_vertices()];
    for kernel in [saliency, saliency_reference] {
        let flat = kernel(&m.vertices, &ones, &nb, &[0.1, 0.2], 1e-10, &go).unwrap();
        assert!(flat.levels.iter().flatten().all(|&x| x == 0.0));
        assert!(flat.combined.iter().all(|&x| x == 0.0));
    }
    // A curvature spike at vertex 0: the most salient vertex is vertex 0's neighbourhood.
    let mut c = vec![0.0; m.n_vertices()];
    c[0] = 1.0;
    let s = saliency(&m.vertices, &c, &nb, &[0.05, 0.08], 1e-10, &go).unwrap();
    let best = (0..c.len()).fold(0, |b, v| if s.combined[v] > s.combined[b] { v } else { b });
    let d = crate::mesh::norm(crate::mesh::sub(m.vertices[best], m.vertices[0]));
    assert!(d < 0.2, "most salient vertex {best} at distance {d}");
}

#[test]
fn identically_zero_levels_are_zero_in_both_kernels() {
    // The straight symmetric capsule of the service tests: on its cylinder the mean
    // curvature is constant, and at the fine scales both neighbourhoods of every vertex see
    // one constant value (or the vertex alone), so some levels are zero in exact arithmetic.
    let m = crate::mesh::generate::capsule(0.25, 0.75, 12, 6, 3);
    let h = crate::descriptors::curvature::mean_curvature(&m.vertices, &m.faces);
    let nb = vertex_neighbours(m.n_vertices(), &m.faces);
    let diag = crate::descriptors::diameter(&m.vertices);
    let sigmas: Vec<f64> = [2.0, 3.0, 4.0, 5.0, 6.0].map(|s| s * 0.003 * diag).to_vec();
    let scale = h.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let noise = NOISE_REL * scale;
    let go = CancelToken::never();
    let fast = saliency(&m.vertices, &h, &nb, &sigmas, noise, &go).unwrap();
    let refk = saliency_reference(&m.vertices, &h, &nb, &sigmas, noise, &go).unwrap();
    let (mut n_flat, mut n_live) = (0, 0);
    for (i, &sg) in sigmas.iter().enumerate() {
        let raw = raw_level(&m.vertices, &h, sg);
        let lo = raw.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = raw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if hi - lo <= 1e-12 * scale {
            // Rounding noise in the direct formula: both kernels return exact zeros.
            n_flat += 1;
            assert!(fast.levels[i].iter().all(|&x| x == 0.0), "fast level {i}");
            assert!(
                refk.levels[i].iter().all(|&x| x == 0.0),
                "reference level {i}"
            );
        } else {
            n_live += 1;
            for (v, r) in raw.iter().enumerate() {
                let want = (r - lo) / (hi - lo);
                assert!(
                    (fast.levels[i][v] - want).abs() < 1e-9,
                    "level {i} vertex {v}"
                );
                assert!(
                    (refk.levels[i][v] - want).abs() < 1e-9,
                    "level {i} vertex {v}"
                );
            }
        }
    }
    assert!(n_flat >= 1 && n_live >= 1, "flat {n_flat}, live {n_live}");
    for (a, b) in fast.combined.iter().zip(&refk.combined) {
        assert!(a.is_finite() && (a - b).abs() < 1e-9 * (1.0 + b.abs()));
    }
    // Without the rule, the flat levels would be rounding noise stretched to [0, 1].
    let raw_noise = saliency_reference(&m.vertices, &h, &nb, &sigmas, 0.0, &go).unwrap();
    let stretched = (0..sigmas.len())
        .filter(|&i| fast.levels[i].iter().all(|&x| x == 0.0))
        .any(|i| raw_noise.levels[i].iter().any(|&x| x > 0.5));
    assert!(
        stretched,
        "the capsule has no noise-only level: the test checks nothing"
    );
}

#[test]
fn a_raised_cancel_flag_stops_both_kernels() {
    let m = crate::mesh::generate::icosphere(2);
    let nb = vertex_neighbours(m.n_vertices(), &m.faces);
    let val: Vec<f64> = m.vertices.iter().map(|p| p[0]).collect();
    let stop = CancelToken::new();
    stop.cancel();
    assert_eq!(
        saliency(&m.vertices, &val, &nb, &[0.1], 0.0, &stop).err(),
        Some(Canceled)
    );
    assert_eq!(
        saliency_reference(&m.vertices, &val, &nb, &[0.1], 0.0, &stop).err(),
        Some(Canceled)
    );
}
