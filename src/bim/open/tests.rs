use super::*;
use crate::cancel::CancelToken;
use crate::mesh::{SurfacePoint, generate};

/// BIM's asymmetric test capsule with holes around the given vertices (radius 0.12, a few
/// faces each), and the input id of every kept vertex.
fn holed_capsule(at: &[usize]) -> (Mesh, Vec<u32>) {
    let m = super::super::tests::bumpy_capsule();
    let centres: Vec<[f64; 3]> = at.iter().map(|&v| m.vertices[v]).collect();
    generate::punch_holes(&m, &centres, 0.12)
}

fn on_real_faces(map: &[SurfacePoint], target: &Mesh) {
    for p in map {
        assert!((p.face as usize) < target.n_faces());
        assert!((p.bary.iter().sum::<f64>() - 1.0).abs() < 1e-9);
    }
}

/// Mean and fraction within 0.05 of the error (Euclidean / √Area, as in BIM's own tests) of
/// BIM from the capsule with holes at `sa` to the capsule with holes at `ta`, rigidly moved and
/// bent, over the source vertices whose true image exists in the target.
fn holed_pair_error(sa: &[usize], ta: &[usize]) -> (f64, f64) {
    let full = super::super::tests::bumpy_capsule();
    let (src, src_ids) = holed_capsule(sa);
    let r = generate::rotation([0.3, -0.5, 0.8], 1.1);
    let (tgt0, tgt_ids) = holed_capsule(ta);
    let tgt = generate::bend_along_x(&tgt0, 6.0).transformed(r, 1.0, [0.5, -2.0, 1.0]);
    let truth_full = generate::bend_along_x(&full, 6.0).transformed(r, 1.0, [0.5, -2.0, 1.0]);
    assert!(src.n_vertices() < full.n_vertices() && tgt.n_vertices() < full.n_vertices());
    let (res, info) = blended_intrinsic_map_open(
        &src,
        &tgt,
        &BimOptions::default(),
        &[],
        &CancelToken::never(),
    )
    .unwrap();
    assert_eq!(
        (info.source.boundary_loops, info.target.boundary_loops),
        (sa.len(), ta.len())
    );
    assert!(info.source.cap_faces > 0 && info.target.cap_faces > 0);
    assert!(info.warning().is_some());
    assert_eq!(res.map.len(), src.n_vertices());
    on_real_faces(&res.map, &tgt);
    assert!(
        res.info.flipped_faces <= src.n_faces() / 50,
        "{} flipped",
        res.info.flipped_faces
    );
    let in_target: std::collections::HashSet<u32> = tgt_ids.iter().copied().collect();
    let s = tgt.area().sqrt();
    let errs: Vec<f64> = (0..src.n_vertices())
        .filter(|&v| in_target.contains(&src_ids[v]))
        .map(|v| {
            let truth = truth_full.vertices[src_ids[v] as usize];
            norm(sub(res.map[v].position(&tgt), truth)) / s
        })
        .collect();
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    let within = errs.iter().filter(|&&e| e <= 0.05).count() as f64 / errs.len() as f64;
    eprintln!("holes {sa:?} -> {ta:?}: mean {mean:.4}, <=0.05 {within:.3}, {info:?}");
    (mean, within)
}

/// Holes at different places in source and target. The closed pair gives 0.017. A hole can
/// change BIM's feature points (around vertex 500 the target gets 5 AGD maxima instead of 4,
/// and the blend is worse, 0.044), so the bound is loose for every configuration and tight for
/// the others.
#[test]
fn bim_runs_on_holed_capsules_and_recovers_the_identity() {
    let runs = [
        holed_pair_error(&[100, 900], &[1000]),
        holed_pair_error(&[300, 700], &[400]),
        holed_pair_error(&[100, 900], &[500]),
    ];
    for (i, &(mean, within)) in runs.iter().enumerate() {
        assert!(
            mean < 0.05 && within > 0.6,
            "run {i}: mean {mean}, within {within}"
        );
    }
    for &(mean, within) in &runs[..2] {
        assert!(
            mean < 0.025 && within > 0.85,
            "mean {mean}, within {within}"
        );
    }
}

#[test]
fn closed_meshes_go_to_bim_unchanged_and_genus_is_named() {
    let full = super::super::tests::bumpy_capsule();
    let no = CancelToken::never();
    let (a, info) =
        blended_intrinsic_map_open(&full, &full, &BimOptions::default(), &[], &no).unwrap();
    let b = super::super::blended_intrinsic_map(&full, &full, &BimOptions::default(), &no).unwrap();
    assert_eq!(a.map, b.map);
    assert!(!info.capped() && info.warning().is_none());
    // a torus with a hole is still genus 1
    let torus = generate::torus(2.0, 0.5, 24, 12);
    let (holed, _) = generate::punch_holes(&torus, &[torus.vertices[0]], 0.2);
    let e = blended_intrinsic_map_open(&full, &holed, &BimOptions::default(), &[], &no);
    match e {
        Err(BimError::NotGenusZero {
            mesh: "target",
            reason,
        }) => {
            assert!(reason.contains("genus 1"), "{reason}")
        }
        other => panic!("{other:?}"),
    }
    // two components
    let two = Mesh::new(
        full.vertices
            .iter()
            .chain(&torus.vertices)
            .copied()
            .collect(),
        full.faces
            .iter()
            .copied()
            .chain(
                torus
                    .faces
                    .iter()
                    .map(|t| t.map(|v| v + full.n_vertices() as u32)),
            )
            .collect(),
    );
    let e = blended_intrinsic_map_open(&two, &full, &BimOptions::default(), &[], &no);
    assert!(
        matches!(&e, Err(BimError::NotGenusZero { mesh: "source", reason }) if reason.contains("components")),
        "{e:?}"
    );
}
