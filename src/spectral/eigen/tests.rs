use super::canonical::clusters;
use super::*;
use crate::mesh::generate;

fn sparse_opts() -> EigenOptions {
    EigenOptions {
        method: EigenMethod::Sparse,
        ..EigenOptions::default()
    }
}

fn sparse(m: &Mesh, k: usize) -> (Eigenbasis, EigenStats) {
    let (b, st) = compute_eigenbasis_stats(m, k, &sparse_opts(), &CancelToken::never()).unwrap();
    assert_eq!(st.method, "sparse-block-lanczos");
    (b, st)
}

/// The largest k' <= k such that pairs k'-1 and k' are not in the same eigenspace (so a
/// basis of k' pairs is unique).
fn complete_k(m: &Mesh, k: usize) -> usize {
    let (b, _) = sparse(m, k + 1);
    (2..=k)
        .rev()
        .find(|&j| b.evals[j] - b.evals[j - 1] > 1e-6 * b.evals[j])
        .unwrap()
}

/// Orthonormality and residuals, the latter relative to the largest eigenvalue.
fn check_quality(b: &Eigenbasis, st: &EigenStats) {
    assert!(
        st.orthonormality_error < 1e-10,
        "{}",
        st.orthonormality_error
    );
    let lmax = b.evals.last().copied().unwrap_or(1.0).max(1e-300);
    assert!(
        b.max_residual < 1e-7 * lmax,
        "residual {} vs lambda_k {lmax}",
        b.max_residual
    );
    assert!(b.evals.windows(2).all(|w| w[0] <= w[1]), "not ascending");
}

#[test]
fn sphere_spectrum_converges_to_l_l_plus_1_with_multiplicity() {
    // l = 0..4: 25 eigenvalues, groups of 2l+1 at l(l+1).
    let mut prev_err = f64::INFINITY;
    for sub in [2, 3, 4] {
        let m = generate::icosphere(sub);
        let (b, st) = sparse(&m, 25);
        check_quality(&b, &st);
        assert_eq!(b.evals[0], 0.0);
        let mut err: f64 = 0.0;
        for l in 1..5usize {
            let exact = (l * (l + 1)) as f64;
            for j in l * l..(l + 1) * (l + 1) {
                err = err.max((b.evals[j] - exact).abs() / exact);
            }
            // the group is separated from its neighbours
            let below = b.evals[l * l - 1];
            assert!(b.evals[l * l] - below > 0.5 * (exact - (l * (l - 1)) as f64));
        }
        assert!(err < 0.15, "icosphere({sub}): relative error {err}");
        assert!(
            err < 0.5 * prev_err,
            "icosphere({sub}): {err} vs {prev_err}"
        );
        prev_err = err;
    }
    assert!(prev_err < 0.01, "finest relative error {prev_err}");
}

#[test]
fn rectangle_matches_neumann_spectrum() {
    let (w, h) = (2.0, 1.0);
    let mut exact: Vec<f64> = Vec::new();
    for i in 0..10 {
        for j in 0..10 {
            let (fi, fj) = (i as f64, j as f64);
            exact.push(std::f64::consts::PI.powi(2) * (fi * fi / (w * w) + fj * fj / (h * h)));
        }
    }
    exact.sort_by(|a, b| a.total_cmp(b));
    let k = 12;
    let mut prev = f64::INFINITY;
    for (nx, ny) in [(20, 10), (40, 20)] {
        let m = generate::rectangle(w, h, nx, ny);
        let (b, st) = sparse(&m, k);
        check_quality(&b, &st);
        let err = (1..k)
            .map(|j| (b.evals[j] - exact[j]).abs() / exact[j])
            .fold(0.0, f64::max);
        assert!(err < 0.5 * prev, "{nx}x{ny}: {err} vs {prev}");
        prev = err;
    }
    assert!(prev < 0.01, "40x20 relative error {prev}");
}

#[test]
fn sparse_matches_dense_reference() {
    for (m, k) in [
        (generate::icosphere(2), 30),
        (generate::capsule(0.5, 1.0, 16, 8, 5), 24),
    ] {
        let k = complete_k(&m, k);
        let (sp, st) = sparse(&m, k);
        check_quality(&sp, &st);
        let de = compute_eigenbasis_dense(&m, k).unwrap();
        for j in 0..k {
            let d = (sp.evals[j] - de.evals[j]).abs();
            assert!(
                d < 1e-9 * de.evals[j].max(1.0),
                "pair {j}: {} vs {}",
                sp.evals[j],
                de.evals[j]
            );
        }
        // same vectors, signs and rotations inside degenerate eigenspaces included
        let d = (&sp.evecs - &de.evecs).norm_max();
        assert!(d < 1e-6, "evecs differ by {d}");
    }
}

#[test]
fn thick_restarts_converge_to_the_same_basis() {
    let m = generate::capsule(0.5, 1.5, 20, 12, 6);
    let k = 40;
    let (full, _) = sparse(&m, k);
    let opts = EigenOptions {
        method: EigenMethod::Sparse,
        block_size: 6,
        max_subspace: 72,
        ..EigenOptions::default()
    };
    let (r, st) = compute_eigenbasis_stats(&m, k, &opts, &CancelToken::never()).unwrap();
    assert!(st.restarts >= 2, "only {} restarts", st.restarts);
    check_quality(&r, &st);
    for j in 0..k {
        assert!((r.evals[j] - full.evals[j]).abs() < 1e-9 * full.evals[j].max(1.0));
    }
    assert!((&r.evecs - &full.evecs).norm_max() < 1e-6);
}

#[test]
fn invariant_under_rigid_motion_and_scaled_by_inverse_square() {
    let m = generate::torus(1.0, 0.35, 30, 14);
    let k = 19; // ends with a complete pair (k = 20 would cut one)
    let (b0, _) = sparse(&m, k);
    let r = generate::rotation([1.0, 2.0, -0.5], 0.7);
    for (s, tr) in [
        (1.0, [3.0, -1.0, 2.0]),
        (1e3, [0.0; 3]),
        (1e-3, [1e-3, 0.0, 0.0]),
    ] {
        let mt = m.transformed(r, s, tr);
        let (b, st) = sparse(&mt, k);
        check_quality(&b, &st);
        assert!(!st.cut_in_cluster);
        assert_eq!(b.evals[0], 0.0);
        for j in 1..k {
            let expect = b0.evals[j] / (s * s);
            assert!(
                (b.evals[j] - expect).abs() < 1e-9 * expect,
                "s = {s}, pair {j}: {} vs {expect}",
                b.evals[j]
            );
        }
        // the eigenvectors (x sqrt(area) to undo the scaling) are the same functions
        let d = (0..k)
            .flat_map(|j| (0..m.n_vertices()).map(move |i| (i, j)))
            .map(|(i, j)| (b.evecs[(i, j)] * s - b0.evecs[(i, j)]).abs())
            .fold(0.0, f64::max);
        assert!(d < 1e-6, "s = {s}: vectors differ by {d}");
    }
}

#[test]
fn same_basis_for_permuted_faces_including_degenerate_eigenspaces() {
    // The icosphere has exactly degenerate eigenspaces (icosahedral symmetry): the basis
    // convention must pick the same vectors whatever rounding the solver sees.
    for m in [
        generate::icosphere(3),
        generate::capsule(0.4, 1.0, 18, 10, 5),
    ] {
        let k = complete_k(&m, 36);
        assert!(k >= 30);
        let (b0, st) = sparse(&m, k);
        assert!(!st.cut_in_cluster, "choose k at the end of an eigenspace");
        let (b1, _) = sparse(&m.clone(), k);
        assert_eq!(b0.evecs, b1.evecs, "not bitwise reproducible");
        let nf = m.n_faces();
        let faces: Vec<[u32; 3]> = (0..nf)
            .map(|f| {
                let t = m.faces[(f * 7919 + 13) % nf];
                [t[1], t[2], t[0]] // rotated corners, same orientation
            })
            .collect();
        let mut seen = vec![false; nf];
        for f in 0..nf {
            seen[(f * 7919 + 13) % nf] = true;
        }
        assert!(seen.iter().all(|&s| s), "not a permutation");
        let mp = Mesh::new(m.vertices.clone(), faces);
        let (bp, _) = sparse(&mp, k);
        for j in 0..k {
            assert!((bp.evals[j] - b0.evals[j]).abs() < 1e-10 * b0.evals[j].max(1.0));
        }
        let d = (&bp.evecs - &b0.evecs).norm_max();
        assert!(d < 1e-7, "permuted faces: evecs differ by {d}");
        // and the stated sign rule holds
        for j in 1..k {
            let s: f64 = (0..m.n_vertices())
                .map(|i| b0.mass[i] * b0.evecs[(i, j)] * probe(i, 0))
                .sum();
            let cl = clusters(&b0.evals, 1, 1e-8);
            let (start, _) = cl.iter().copied().find(|&(a, e)| a <= j && j < e).unwrap();
            let sj: f64 = (0..m.n_vertices())
                .map(|i| b0.mass[i] * b0.evecs[(i, j)] * probe(i, j - start))
                .sum();
            assert!(sj > 0.0, "pair {j}: <phi, w> = {sj} (first probe {s})");
        }
    }
}

#[test]
fn two_components_give_two_zero_eigenvalues() {
    let a = generate::icosphere(2);
    let t = generate::torus(1.0, 0.3, 24, 12).transformed(
        generate::rotation([0.0, 0.0, 1.0], 0.0),
        1.0,
        [5.0, 0.0, 0.0],
    );
    let na = a.n_vertices() as u32;
    let mut v = a.vertices.clone();
    v.extend_from_slice(&t.vertices);
    let mut f = a.faces.clone();
    f.extend(t.faces.iter().map(|x| [x[0] + na, x[1] + na, x[2] + na]));
    let both = Mesh::new(v, f);
    let k = 20;
    let (b, st) = sparse(&both, k);
    check_quality(&b, &st);
    assert_eq!(st.components, 2);
    assert_eq!((b.evals[0], b.evals[1]), (0.0, 0.0));
    assert!(b.evals[2] > 0.1);
    // kernel vectors: the normalised indicators of each component
    let area_a: f64 = b.mass[..na as usize].iter().sum();
    assert!((b.evecs[(0, 0)] - 1.0 / area_a.sqrt()).abs() < 1e-12);
    assert_eq!(b.evecs[(na as usize, 0)], 0.0);
    // the spectrum is the union of the two spectra
    let (ba, _) = sparse(&a, k);
    let (bt, _) = sparse(&t, k);
    let mut union: Vec<f64> = ba.evals.iter().chain(&bt.evals).copied().collect();
    union.sort_by(|x, y| x.total_cmp(y));
    for (j, u) in union.iter().take(k).enumerate() {
        assert!((b.evals[j] - u).abs() < 1e-9 * u.max(1.0), "pair {j}");
    }
}

#[test]
fn cancel_flag_stops_the_solver() {
    let m = generate::icosphere(3);
    let flag = CancelToken::new();
    flag.cancel();
    let r = compute_eigenbasis(&m, 30, &sparse_opts(), &flag);
    assert_eq!(r.unwrap_err(), SpectralError::Canceled(Canceled));
}

#[test]
fn bad_requests_are_errors() {
    let m = generate::icosphere(1);
    assert!(matches!(
        compute_eigenbasis(&m, 43, &EigenOptions::default(), &CancelToken::never()),
        Err(SpectralError::TooManyEigenpairs { k: 43, n: 42 })
    ));
    let mut iso = m.clone();
    iso.vertices.push([9.0, 9.0, 9.0]); // isolated vertex: zero mass
    assert!(matches!(
        compute_eigenbasis(&iso, 5, &EigenOptions::default(), &CancelToken::never()),
        Err(SpectralError::NonPositiveMass { vertex: 42, .. })
    ));
    // small mesh: automatic choice falls back to dense, and still gives l(l+1) groups
    let (b, st) =
        compute_eigenbasis_stats(&m, 4, &EigenOptions::default(), &CancelToken::never()).unwrap();
    assert_eq!(st.method, "dense");
    assert!(b.evals[1..4].iter().all(|&x| (x - 2.0).abs() < 0.3));
}

/// The thread budget changes the basis by rounding only (module doc): with 1, 2 and 3 threads
/// the eigenvalues agree to 1e-13 (relative), the eigenvectors to 1e-10 in A-norm with the same
/// signs (rotations inside degenerate eigenspaces included: the sphere), and the cache key is
/// the same; on a sphere (degenerate eigenspaces) and on a capsule forced through thick
/// restarts. (On these meshes the results are in fact bit-identical today.)
#[test]
fn same_basis_whatever_the_thread_count() {
    let cases = [
        (generate::icosphere(3), 40, 0),
        (generate::capsule(0.5, 1.5, 24, 14, 7), 30, 72),
    ];
    for (m, k, max_subspace) in cases {
        let run = |threads: usize| {
            let opts = EigenOptions {
                threads,
                max_subspace,
                ..sparse_opts()
            };
            compute_eigenbasis_stats(&m, k, &opts, &CancelToken::never()).unwrap()
        };
        let (b1, s1) = run(1);
        check_quality(&b1, &s1);
        if max_subspace > 0 {
            assert!(s1.restarts > 0, "no restart to test");
        }
        for threads in [2, 3] {
            let (bt, st) = run(threads);
            check_quality(&bt, &st);
            assert_eq!(bt.key, b1.key, "cache key depends on the thread count");
            for j in 0..k {
                let (l1, lt) = (b1.evals[j], bt.evals[j]);
                assert!(
                    (l1 - lt).abs() <= 1e-13 * l1.abs().max(b1.evals[k - 1] * 1e-3),
                    "{threads} threads: eigenvalue {j}: {l1} vs {lt}"
                );
                let (c1, ct) = (b1.evecs.col(j), bt.evecs.col(j));
                let (mut d2, mut dot) = (0.0, 0.0);
                for i in 0..m.n_vertices() {
                    let a = b1.mass[i];
                    d2 += a * (c1[i] - ct[i]).powi(2);
                    dot += a * c1[i] * ct[i];
                }
                assert!(dot > 0.0, "{threads} threads: eigenvector {j} flipped");
                assert!(
                    d2.sqrt() <= 1e-10,
                    "{threads} threads: eigenvector {j} differs by {} (A-norm)",
                    d2.sqrt()
                );
            }
        }
    }
}
