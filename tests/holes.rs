//! A matching job without an initial map on meshes with holes: T0 comes from Blended Intrinsic
//! Maps on capped copies, and the result refers to the user's meshes.

use flowmatch::cancel::CancelToken;
use flowmatch::mesh::generate;
use flowmatch::pipeline::{DirectBasis, PipelineInput, PipelineOptions, run};
use std::sync::Arc;

#[test]
fn match_runs_on_holed_capsules_without_an_initial_map() {
    // a capsule with three bumps (BIM needs at least 3 AGD maxima)
    let mut full = generate::capsule(0.4, 1.2, 24, 16, 6);
    for p in full.vertices.iter_mut() {
        let rho = (p[1] * p[1] + p[2] * p[2]).sqrt();
        if rho < 1e-9 {
            continue;
        }
        let mut grow = 0.0;
        for (x0, dir, h) in [(-0.5, 1.0, 0.55), (0.3, -1.0, 0.4), (0.95, 1.0, 0.3)] {
            let d2 = (p[0] - x0).powi(2) + (p[1] - 0.4 * dir).powi(2) + p[2] * p[2];
            grow += h * f64::exp(-d2 / (0.22 * 0.22));
        }
        p[1] *= (rho + grow) / rho;
        p[2] *= (rho + grow) / rho;
    }
    let at = |i: usize| full.vertices[i];
    let (src, _) = generate::punch_holes(&full, &[at(40), at(300)], 0.15);
    let (tgt0, _) = generate::punch_holes(&full, &[at(200)], 0.15);
    let tgt = generate::bend_along_x(&tgt0, 6.0);
    let input = PipelineInput {
        source: Arc::new(src.clone()),
        target: Arc::new(tgt.clone()),
        initial_map: None,
        functional_map: None,
        y_basis: None,
        model: None,
        ground_truth: None,
        options: PipelineOptions {
            k: 20,
            fields: 8,
            max_iters: 20,
            ..Default::default()
        },
    };
    let r = run(&input, &DirectBasis, &|_, _| {}, &CancelToken::never()).unwrap();
    assert_eq!(r.source.vertices, src.n_vertices());
    assert_eq!(r.map.face.len(), src.n_vertices());
    assert!(r.map.face.iter().all(|&f| (f as usize) < tgt.n_faces()));
    assert!(
        r.map
            .vertex
            .iter()
            .all(|&v| (v as usize) < tgt.n_vertices())
    );
    let w = r.warnings.join("\n");
    assert!(
        w.contains("2 boundary loop(s)") && w.contains("capped"),
        "{w}"
    );
}
