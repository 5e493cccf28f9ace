use super::project::{closest_on_triangle, corner_weighted_on_triangle};
use super::*;
use crate::cancel::CancelToken;
use crate::flow::tracer::{TraceOptions, Tracer};
use crate::mesh::MeshGeometry;
use crate::mesh::{cross, dot, generate, scale};
use crate::spectral::{EigenOptions, compute_eigenbasis};

/// [`RefineSetup::refine`] on fresh geometries of `n` and `m`.
#[allow(clippy::too_many_arguments)]
fn refine(
    n: &Mesh,
    bn: &Eigenbasis,
    m: &Mesh,
    bm: &Eigenbasis,
    init: &[SurfacePoint],
    fixed_c: Option<MatRef<'_, f64>>,
    fallback: Option<&[SurfacePoint]>,
    opts: &RefineOptions,
    cancel: &CancelToken,
) -> Result<RefineResult, RefineError> {
    let (gn, gm) = (MeshGeometry::new(n), MeshGeometry::new(m));
    RefineSetup::new(&gn, &gm, bn, bm, opts)?.refine(init, fixed_c, fallback, opts, cancel)
}

/// A triangle of R^5 for the point-step tests.
const TRIANGLE_R5: [[f64; 5]; 3] = [
    [0.0, 0.0, 0.0, 0.0, 0.0],
    [1.0, 0.2, 0.0, -0.3, 0.1],
    [0.1, 1.0, 0.4, 0.0, -0.2],
];

#[test]
fn corner_weighted_point_matches_a_dense_search_and_tends_to_the_nearest_corner() {
    let [a, b, c] = TRIANGLE_R5;
    let queries = [
        [0.3, 0.3, 0.5, 0.2, -0.4],
        [2.0, 0.0, 0.0, 0.0, 0.0],
        [0.45, 0.5, 0.2, -0.1, -0.05],
        [0.6, 0.7, 0.1, -0.2, 0.0],
    ];
    let d2 =
        |x: &[f64], y: &[f64]| -> f64 { x.iter().zip(y).map(|(s, t)| (s - t) * (s - t)).sum() };
    for beta in [0.25, 0.6] {
        for p in &queries {
            let (bary, j) = corner_weighted_on_triangle(p, &a, &b, &c, beta);
            assert!(
                bary.iter().all(|&x| x >= -1e-12) && (bary.iter().sum::<f64>() - 1.0).abs() < 1e-12
            );
            // J evaluated directly, on the returned point and on a grid
            let objective = |u: f64, v: f64, w: f64| {
                let x: Vec<f64> = (0..5).map(|t| u * a[t] + v * b[t] + w * c[t]).collect();
                (1.0 - beta) * d2(p, &x) + beta * (u * d2(p, &a) + v * d2(p, &b) + w * d2(p, &c))
            };
            assert!((objective(bary[0], bary[1], bary[2]) - j).abs() < 1e-12);
            let n = 400;
            let mut best = f64::INFINITY;
            for i in 0..=n {
                for k in 0..=(n - i) {
                    let (v, w) = (i as f64 / n as f64, k as f64 / n as f64);
                    best = best.min(objective(1.0 - v - w, v, w));
                }
            }
            assert!(j <= best + 1e-12, "{beta} {p:?}: {j} > grid {best}");
            assert!(best - j < 1e-4, "{beta} {p:?}: {j} far below grid {best}");
        }
    }
    // beta = 0 is the closest point; beta near 1 the nearest corner
    let p = [0.45, 0.5, 0.2, -0.1, -0.05];
    assert_eq!(
        corner_weighted_on_triangle(&p, &a, &b, &c, 0.0),
        closest_on_triangle(&p, &a, &b, &c)
    );
    let (inside, _) = closest_on_triangle(&p, &a, &b, &c);
    assert!(inside.iter().all(|&x| x > 0.05), "{inside:?}");
    let nearest = [d2(&p, &a), d2(&p, &b), d2(&p, &c)]
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))
        .map(|(i, _)| i)
        .unwrap_or(0);
    let (corner, _) = corner_weighted_on_triangle(&p, &a, &b, &c, 0.99);
    assert!((corner[nearest] - 1.0).abs() < 1e-12, "{corner:?}");
}

#[test]
fn closest_point_on_a_triangle_in_r5_matches_a_dense_search() {
    let [a, b, c] = TRIANGLE_R5;
    let queries = [
        [0.3, 0.3, 0.5, 0.2, -0.4],
        [2.0, 0.0, 0.0, 0.0, 0.0],
        [-1.0, -1.0, 0.3, 0.0, 0.0],
        [0.6, 0.7, 0.1, -0.2, 0.0],
        [0.0, 2.0, 1.0, 0.0, -0.5],
    ];
    for p in &queries {
        let (bary, d2) = closest_on_triangle(p, &a, &b, &c);
        assert!(
            bary.iter().all(|&x| x >= -1e-12) && (bary.iter().sum::<f64>() - 1.0).abs() < 1e-12
        );
        let n = 400;
        let mut best = f64::INFINITY;
        for i in 0..=n {
            for j in 0..=(n - i) {
                let (v, w) = (i as f64 / n as f64, j as f64 / n as f64);
                let d: f64 = (0..5)
                    .map(|t| {
                        let q = a[t] + v * (b[t] - a[t]) + w * (c[t] - a[t]);
                        (q - p[t]) * (q - p[t])
                    })
                    .sum();
                best = best.min(d);
            }
        }
        assert!(d2 <= best + 1e-12, "{p:?}: {d2} > grid {best}");
        assert!(best - d2 < 1e-4, "{p:?}: {d2} far below grid {best}");
    }
}

/// Target M: an ellipsoid; source N: the same mesh bent (nearly isometric; identity ground
/// truth); T0: the identity pushed by a smooth tangential flow on M (a few edge lengths).
fn pair() -> (Mesh, Mesh, Vec<SurfacePoint>) {
    let m = generate::ellipsoid(3, [1.2, 0.8, 0.6]);
    let n = generate::bend_along_x(&m, 2.0);
    let field: Vec<[f64; 3]> = (0..m.n_faces())
        .map(|f| {
            let c = m.face_centroid(f);
            let v = scale(cross([0.3, 0.4, 1.0], c), 0.12);
            let nf = m.face_normal_scaled(f);
            let nf = scale(nf, 1.0 / norm(nf));
            sub(v, scale(nf, dot(v, nf)))
        })
        .collect();
    let g = crate::mesh::MeshGeometry::new(&m);
    let tr = Tracer::new(&g);
    let starts: Vec<SurfacePoint> = (0..m.n_vertices() as u32)
        .map(|v| SurfacePoint::at_vertex(&m, &tr.topology().vertex_faces, v).unwrap())
        .collect();
    let t0 = tr
        .trace(
            &field,
            &starts,
            &TraceOptions::default(),
            &CancelToken::never(),
        )
        .unwrap()
        .0;
    (n, m, t0)
}

fn mean_err(m: &Mesh, pts: &[SurfacePoint]) -> f64 {
    pts.iter()
        .enumerate()
        .map(|(v, p)| norm(sub(p.position(m), m.vertices[v])))
        .sum::<f64>()
        / pts.len() as f64
}

#[test]
fn refinement_recovers_the_identity_with_the_true_c_and_by_zoomout() {
    let (n, m, t0) = pair();
    let k = 40;
    let bn = compute_eigenbasis(&n, k, &EigenOptions::default(), &CancelToken::never()).unwrap();
    let bm = compute_eigenbasis(&m, k, &EigenOptions::default(), &CancelToken::never()).unwrap();
    // C_gt = Phi_N^T A_N Phi_M (the identity vertex map)
    let c_gt = crate::fmap::convert::vertex_map_to_fmap_kernel(
        &(0..n.n_vertices() as u32).collect::<Vec<_>>(),
        bn.evecs.as_ref(),
        &bn.mass,
        bm.evecs.as_ref(),
    )
    .unwrap();
    let e0 = mean_err(&m, &t0);
    let tn = m.face_normals();
    let flips0 = flipped_faces(&n, &m, &tn, &t0)
        .iter()
        .filter(|&&f| f)
        .count();
    let cancel = CancelToken::new();
    let fixed = RefineOptions {
        fixed_c: true,
        final_iterations: 12,
        ..Default::default()
    };
    let with_c_gt = |opts: &RefineOptions| {
        refine(
            &n,
            &bn,
            &m,
            &bm,
            &t0,
            Some(c_gt.as_ref()),
            None,
            opts,
            &cancel,
        )
        .unwrap()
    };
    let r = with_c_gt(&fixed);
    let e1 = mean_err(&m, &r.points);
    eprintln!(
        "fixed C_gt: {e0:.4} -> {e1:.4}, flips {flips0} -> {:?}",
        r.passes
    );
    assert!(e0 > 0.03, "T0 should be off by a few edges: {e0}");
    assert!(e1 < 0.35 * e0, "fixed C_gt: {e0} -> {e1}");
    assert_eq!(r.flipped_initial, flips0);
    assert_eq!(r.flipped_final, 0);

    // The barrier-constrained polish under the same fixed C: every accepted move lowers its
    // point's energy (the local search includes the current face), so the energy never rises;
    // no face is flipped by it.
    let polished = RefineOptions {
        polish: 3,
        ..fixed.clone()
    };
    let rp = with_c_gt(&polished);
    assert_eq!(rp.passes, r.passes);
    assert!(!rp.polish.is_empty());
    let last = r.passes.last().unwrap().energy;
    eprintln!("polish: {:?}", rp.polish);
    for w in rp.polish.windows(2) {
        assert!(w[1].energy <= w[0].energy + 1e-12, "{:?}", rp.polish);
    }
    assert!(rp.polish.iter().all(|p| p.flipped == 0));
    assert_eq!(rp.flipped_final, 0);
    assert!(rp.polish[0].energy.is_finite() && last.is_finite());
    assert!(mean_err(&m, &rp.points) < 0.35 * e0);

    // ZoomOut re-estimation at the full size (no C given), with the Dirichlet channel: on this
    // coarse pair the plain projection (mu = 0, the default) drifts to 1.26 e0 (the pipeline
    // refines only from k = refine.min_k = 100 on).
    let zo = RefineOptions {
        k0: k,
        final_iterations: 4,
        dirichlet: 1.0,
        ..Default::default()
    };
    let r = refine(&n, &bn, &m, &bm, &t0, None, None, &zo, &cancel).unwrap();
    let e2 = mean_err(&m, &r.points);
    eprintln!("zoomout: {e0:.4} -> {e2:.4}, {:?}", r.passes);
    // It lowers the alignment energy it minimises; on this coarse pair (642 vertices, k = 40)
    // that does not buy accuracy (SCAPE: docs/results/refine.md), so only bound the error.
    let en: Vec<f64> = r.passes.iter().map(|p| p.energy).collect();
    assert!(en[en.len() - 1] < 0.9 * en[0], "zoomout energy {en:?}");
    assert!(e2 < 1.2 * e0, "zoomout: {e0} -> {e2}");
    assert_eq!(r.c.nrows(), k);
    assert_eq!(r.flipped_final, 0);

    cancel.cancel();
    assert_eq!(
        refine(&n, &bn, &m, &bm, &t0, None, None, &zo, &cancel).unwrap_err(),
        RefineError::Canceled(Canceled)
    );
}

#[test]
fn invalid_refine_inputs_are_named() {
    let (n, m, t0) = pair();
    let bn = compute_eigenbasis(&n, 10, &EigenOptions::default(), &CancelToken::never()).unwrap();
    let bm = compute_eigenbasis(&m, 10, &EigenOptions::default(), &CancelToken::never()).unwrap();
    let c = CancelToken::never();
    let bad = |o: RefineOptions| refine(&n, &bn, &m, &bm, &t0, None, None, &o, &c).unwrap_err();
    assert!(matches!(
        bad(RefineOptions {
            step: 0,
            ..Default::default()
        }),
        RefineError::InvalidOption(_)
    ));
    for corner_weight in [-0.1, 1.0, f64::NAN] {
        assert!(matches!(
            bad(RefineOptions {
                corner_weight,
                ..Default::default()
            }),
            RefineError::InvalidOption(_)
        ));
    }
    assert!(matches!(
        bad(RefineOptions {
            k_final: Some(11),
            ..Default::default()
        }),
        RefineError::InvalidOption(_)
    ));
    assert!(matches!(
        bad(RefineOptions {
            fixed_c: true,
            ..Default::default()
        }),
        RefineError::InvalidOption(_)
    ));
    // a setup factorised for one smoothing refuses options that need another
    let (gn, gm) = (MeshGeometry::new(&n), MeshGeometry::new(&m));
    let smoothed = RefineOptions {
        dirichlet: 1.0,
        smoothing: 1.0,
        ..Default::default()
    };
    let setup = RefineSetup::new(&gn, &gm, &bn, &bm, &smoothed).unwrap();
    for o in [
        RefineOptions {
            smoothing: 2.0,
            ..smoothed.clone()
        },
        RefineOptions {
            dirichlet: 0.0,
            ..smoothed.clone()
        },
    ] {
        assert!(matches!(
            setup.refine(&t0, None, None, &o, &c),
            Err(RefineError::InvalidOption(_))
        ));
    }
    // and one without a smoother (the default mu = 0) refuses options that need one
    let plain = RefineSetup::new(&gn, &gm, &bn, &bm, &RefineOptions::default()).unwrap();
    assert!(matches!(
        plain.refine(&t0, None, None, &smoothed, &c),
        Err(RefineError::InvalidOption(_))
    ));
    let short = &t0[..10];
    assert!(matches!(
        refine(
            &n,
            &bn,
            &m,
            &bm,
            short,
            None,
            None,
            &RefineOptions::default(),
            &c
        ),
        Err(RefineError::Shape(_))
    ));
}
