use super::*;
use crate::flow::tracer::trace_from_vertices;
use crate::mesh::{SurfacePoint, cross, dot, generate, norm, scale, sub};
use faer::Mat;

fn ellipsoid(sub_: usize) -> Mesh {
    generate::ellipsoid(sub_, [1.2, 0.8, 0.6])
}

/// A smooth non-isometric field: a rotation about a tilted axis plus a constant push along y,
/// projected on each face.
fn distortion_field(m: &Mesh, amp: f64) -> Vec<[f64; 3]> {
    let axis = [0.2, 0.5, 1.0];
    let axis = scale(axis, 1.0 / norm(axis));
    (0..m.n_faces())
        .map(|f| {
            let c = m.face_centroid(f);
            let mut v = scale(cross(axis, c), 0.35 * amp);
            v[1] += 0.25 * amp * (1.0 - c[1] * c[1]);
            let n = m.face_normal_scaled(f);
            let n = scale(n, 1.0 / norm(n));
            sub(v, scale(n, dot(v, n)))
        })
        .collect()
}

fn mean_err(m: &Mesh, pts: &[SurfacePoint], truth: &[u32]) -> f64 {
    pts.iter()
        .zip(truth)
        .map(|(p, &t)| norm(sub(p.position(m), m.vertices[t as usize])))
        .sum::<f64>()
        / pts.len() as f64
}

fn out_points(r: &MatchResult) -> Vec<SurfacePoint> {
    r.map.points()
}

fn input(
    m: &Arc<Mesh>,
    t0: &[SurfacePoint],
    c: Mat<f64>,
    kind: FieldBasisKind,
    k: usize,
    n: usize,
) -> PipelineInput {
    PipelineInput {
        source: m.clone(),
        target: m.clone(),
        initial_map: Some(InitialMap::Points {
            face: t0.iter().map(|p| p.face).collect(),
            bary: t0.iter().map(|p| p.bary).collect(),
        }),
        functional_map: Some(c),
        y_basis: None,
        model: None,
        ground_truth: None,
        options: PipelineOptions {
            k,
            fields: n,
            max_iters: 100,
            field_basis: kind,
            ..Default::default()
        },
    }
}

#[test]
fn recovers_the_ground_truth_from_a_flowed_initial_map() {
    let m = Arc::new(ellipsoid(3));
    let t0 = trace_from_vertices(&m, &distortion_field(&m, 1.0));
    let id: Vec<u32> = (0..m.n_vertices() as u32).collect();
    let e0 = mean_err(&m, &t0, &id);
    assert!(e0 > 0.15, "T0 is not distorted enough: {e0}");
    for kind in [FieldBasisKind::LaplaceBeltrami, FieldBasisKind::Hodge] {
        let k = 30;
        let inp = input(&m, &t0, Mat::identity(k, k), kind, k, 20);
        let r = run(&inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).unwrap();
        let e = mean_err(&m, &out_points(&r), &id);
        let (fi, ff) = (r.objective.initial, r.objective.final_value);
        eprintln!("{kind:?}: T0 mean err {e0:.4}, output {e:.4}, objective {fi:.4} -> {ff:.4}");
        assert!(ff < 0.5 * fi);
        assert!(e < 0.2 * e0, "{kind:?}: output mean error {e} vs T0 {e0}");
    }
}

#[test]
fn result_metrics_show_what_the_flow_changed() {
    // Issue 5 layout: {"flow": M, "initial": M, "nn": M}; with the identity ground truth the
    // flow's geodesic error is below T0's.
    let m = Arc::new(ellipsoid(3));
    let t0 = trace_from_vertices(&m, &distortion_field(&m, 1.0));
    let k = 30;
    let mut inp = input(
        &m,
        &t0,
        Mat::identity(k, k),
        FieldBasisKind::LaplaceBeltrami,
        k,
        20,
    );
    inp.ground_truth = Some(GroundTruth::Identity);
    let r = run(&inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).unwrap();
    // The serialised layout, as clients read it.
    let j = serde_json::to_value(&r).unwrap();
    let err = |w: &str| j["metrics"][w]["geodesic_error"]["mean"].as_f64().unwrap();
    assert!(
        err("flow") < 0.5 * err("initial"),
        "{} vs {}",
        err("flow"),
        err("initial")
    );
    assert!(err("nn").is_finite());
    for w in ["flow", "initial", "nn"] {
        assert!(j["metrics"][w]["edge_stretch"]["p99"].as_f64().unwrap() > 0.0);
        assert_eq!(
            j["metrics"][w]["geodesic_error"]["curve"]
                .as_array()
                .unwrap()
                .len(),
            101
        );
    }
    inp.ground_truth = None;
    let r = run(&inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).unwrap();
    let j = serde_json::to_value(&r).unwrap();
    assert!(j["metrics"]["flow"].get("geodesic_error").is_none());
    assert!(j["metrics"]["flow"]["distortion"]["r"].is_array());
    assert!(j["metrics"]["flow"]["untangle"]["passes"].is_number());
}

#[test]
fn symmetric_blend_keeps_the_orientation_of_t0() {
    let m = Arc::new(ellipsoid(3));
    let n = m.n_vertices();
    // mirror x -> -x as a vertex permutation
    let sym: Vec<u32> = m
        .vertices
        .iter()
        .map(|p| {
            let q = [-p[0], p[1], p[2]];
            (0..n)
                .min_by(|&a, &b| {
                    norm(sub(m.vertices[a], q)).total_cmp(&norm(sub(m.vertices[b], q)))
                })
                .unwrap() as u32
        })
        .collect();
    let k = 30;
    let b = DirectBasis.basis(&m, k).unwrap().0;
    let topo = crate::mesh::Topology::new(&m);
    let sym_pts: Vec<SurfacePoint> = sym
        .iter()
        .map(|&v| SurfacePoint::at_vertex(&m, &topo.vertex_faces, v).unwrap())
        .collect();
    let c_s = crate::fmap::surface_map_to_fmap(&sym_pts, &m, &b, &b, k, k).unwrap();
    let c = (Mat::<f64>::identity(k, k) + &c_s) * faer::Scale(0.5);
    let t0 = trace_from_vertices(&m, &distortion_field(&m, 0.6));
    let id: Vec<u32> = (0..n as u32).collect();
    let e0 = mean_err(&m, &t0, &id);
    for kind in [FieldBasisKind::LaplaceBeltrami, FieldBasisKind::Hodge] {
        let r = run(
            &input(&m, &t0, c.clone(), kind, k, 20),
            &DirectBasis,
            &|_, _| {},
            &CancelToken::never(),
        )
        .unwrap();
        let out = out_points(&r);
        let e_id = mean_err(&m, &out, &id);
        let e_sym = mean_err(&m, &out, &sym);
        eprintln!(
            "{kind:?}: T0 err {e0:.4}; output err vs identity {e_id:.4}, vs mirror {e_sym:.4}"
        );
        assert!(e_id < 0.25 * e_sym, "{kind:?}: drifted towards the mirror");
        assert!(e_id < e0, "{kind:?}: output {e_id} worse than T0 {e0}");
    }
}

#[test]
fn invalid_inputs_are_named() {
    let m = Arc::new(generate::icosphere(1));
    let k = 10;
    let t0: Vec<SurfacePoint> = vec![
        SurfacePoint {
            face: 0,
            bary: [1.0, 0.0, 0.0]
        };
        m.n_vertices()
    ];
    let base = input(
        &m,
        &t0,
        Mat::identity(k, k),
        FieldBasisKind::LaplaceBeltrami,
        k,
        4,
    );
    let err = |inp: &PipelineInput| {
        run(inp, &DirectBasis, &|_, _| {}, &CancelToken::never())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    };
    let mut a = base.clone();
    a.initial_map = Some(InitialMap::Vertex { vertex: vec![0; 5] });
    assert!(err(&a).contains("initial_map.vertex has 5 entries"));
    let mut a = base.clone();
    let mut v = vec![0u32; m.n_vertices()];
    v[3] = 999;
    a.initial_map = Some(InitialMap::Vertex { vertex: v });
    assert!(err(&a).contains("initial_map.vertex[3] = 999"));
    let mut a = base.clone();
    a.functional_map = Some(Mat::identity(k + 1, k));
    assert!(err(&a).contains("functional_map has shape 11 x 10"));
    let mut a = base.clone();
    a.initial_map = None;
    a.source = Arc::new(generate::torus(2.0, 0.5, 12, 6));
    assert_eq!(
        run(&a, &DirectBasis, &|_, _| {}, &CancelToken::never())
            .err()
            .unwrap()
            .code(),
        "initial_map_required"
    );
    let cancel = CancelToken::new();
    cancel.cancel();
    assert!(matches!(
        run(&base, &DirectBasis, &|_, _| {}, &cancel),
        Err(PipelineError::Canceled(_))
    ));
}

/// Raises `cancel` from the first progress call of `stage` (after the stage's entry check,
/// so only the checks inside the stage can see it), asserts that the run stops there, and
/// that the same input without the flag runs to the end.
fn assert_cancel_stops_inside(inp: &PipelineInput, stage: Stage) {
    let cancel = CancelToken::never();
    let stages = std::sync::Mutex::new(Vec::new());
    let progress = |s: Stage, f: f64| {
        stages.lock().unwrap().push((s, f));
        if s == stage {
            cancel.cancel();
        }
    };
    let r = run(inp, &DirectBasis, &progress, &cancel);
    assert!(
        matches!(r, Err(PipelineError::Canceled(_))),
        "{:?}",
        r.err()
    );
    assert_eq!(stages.lock().unwrap().last(), Some(&(stage, 0.0)));
    assert!(run(inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).is_ok());
}

/// T0 = the identity, one surface point at every vertex.
fn identity_points(m: &Mesh) -> Vec<SurfacePoint> {
    let vf = crate::mesh::Topology::new(m).vertex_faces;
    (0..m.n_vertices() as u32)
        .map(|v| SurfacePoint::at_vertex(m, &vf, v).unwrap())
        .collect()
}

#[test]
fn a_cancel_during_the_hodge_basis_stops_inside_the_stage() {
    // Only the checks inside the Hodge solver and the operator loop can see the flag.
    let m = Arc::new(ellipsoid(2));
    let t0 = identity_points(&m);
    let inp = input(&m, &t0, Mat::identity(20, 20), FieldBasisKind::Hodge, 20, 8);
    assert_cancel_stops_inside(&inp, Stage::VectorFieldBasis);
}

#[test]
fn a_cancel_during_the_descriptor_functional_map_stops_inside_the_stage() {
    // No C given: only the checks inside descriptors / the fit can see the flag.
    let m = Arc::new(ellipsoid(2));
    let t0 = identity_points(&m);
    let mut inp = input(
        &m,
        &t0,
        Mat::identity(20, 20),
        FieldBasisKind::LaplaceBeltrami,
        20,
        8,
    );
    inp.functional_map = None;
    for zoomout in [false, true] {
        inp.options.zoomout = zoomout;
        assert_cancel_stops_inside(&inp, Stage::Descriptors);
    }
}

#[test]
fn the_flow_follows_the_chosen_functional_map_and_says_which() {
    let m = Arc::new(ellipsoid(3));
    let t0 = identity_points(&m);
    let k = 30;
    let mut inp = input(
        &m,
        &t0,
        Mat::identity(k, k),
        FieldBasisKind::LaplaceBeltrami,
        k,
        8,
    );
    // A given C is used as it is.
    let r = run(&inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).unwrap();
    assert_eq!(r.functional_map.chosen, FmapOrigin::Given);
    assert!(r.functional_map.candidates.is_empty());
    // Estimated with ZoomOut: one oriented fit per weight and ZoomOut of C_T0, compared by
    // their ZoomOut energy; T0 is exact on this self pair, so ZoomOut of C_T0 keeps the
    // identity and its energy is the smallest.
    inp.functional_map = None;
    inp.options.refine.min_k = 0;
    let r = run(&inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).unwrap();
    let c = &r.functional_map.candidates;
    let n = super::functional_map::DESCRIPTOR_CANDIDATES.len();
    assert_eq!(c.len(), n + 1);
    for (i, (w, f)) in super::functional_map::DESCRIPTOR_CANDIDATES
        .iter()
        .enumerate()
    {
        assert_eq!(c[i].origin, FmapOrigin::OrientedZoomout);
        assert_eq!(c[i].orient_weight, Some(*w));
        assert_eq!(c[i].family_weights, *f);
    }
    assert_eq!(c[n].origin, FmapOrigin::ZoomoutOfInitialMap);
    let best = (0..c.len())
        .min_by(|&a, &b| c[a].zoomout_energy.total_cmp(&c[b].zoomout_energy))
        .unwrap();
    assert_eq!(r.functional_map.chosen, c[best].origin);
    assert!(c[n].zoomout_energy < 1e-6, "{c:?}");
    // The refinement ran from the flowed map, from the chosen C's point map, and from the
    // other candidates' point maps that differ from those.
    let RefineReport::Ran { candidates, .. } = &r.objective.refine else {
        panic!("refinement skipped: {:?}", r.objective.refine)
    };
    assert!((2..=n + 2).contains(&candidates.len()), "{candidates:?}");
    assert_eq!(candidates[0].start, crate::refine::RefineStart::Flow);
    assert_eq!(candidates[1].fmap_candidate, Some(best));
    assert!(
        candidates[1..]
            .iter()
            .all(|c| c.start == crate::refine::RefineStart::Nn)
    );
    let mut seen: Vec<usize> = candidates[1..]
        .iter()
        .filter_map(|c| c.fmap_candidate)
        .collect();
    seen.sort_unstable();
    seen.dedup();
    assert_eq!(seen.len(), candidates.len() - 1, "a candidate ran twice");
    // The baseline is the chosen C's point map: here the identity.
    let id = (0..m.n_vertices() as u32).filter(|&v| r.baseline.nn.vertex[v as usize] == v);
    assert!(id.count() as f64 > 0.95 * m.n_vertices() as f64);
    // Without ZoomOut: the plain fit.
    inp.options.zoomout = false;
    let r = run(&inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).unwrap();
    assert_eq!(r.functional_map.chosen, FmapOrigin::DescriptorFit);
}

#[test]
fn a_model_learned_at_another_k_is_refused() {
    let m = Arc::new(ellipsoid(1));
    let id: Vec<u32> = (0..m.n_vertices() as u32).collect();
    let t0 = crate::correspondence::vertex_map_points(&m, &id).unwrap();
    let mut inp = input(
        &m,
        &t0,
        Mat::identity(8, 8),
        FieldBasisKind::LaplaceBeltrami,
        8,
        4,
    );
    let model = crate::learn::model::example_model(); // k = 6
    inp.model = Some(Arc::new(model));
    match validate_input(&inp) {
        Err(PipelineError::InvalidInput(msg)) => {
            assert!(msg.contains("learned at k = 6"), "{msg}")
        }
        other => panic!("{other:?}"),
    }
}
