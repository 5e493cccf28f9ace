use super::*;
use crate::mesh::{Topology, generate};

/// An asymmetric genus-0 test shape: a capsule along x with three bumps of different sizes
/// pointing along ±y (no mirror or rotational symmetry), 1250 vertices.
pub fn bumpy_capsule() -> Mesh {
    let mut m = generate::capsule(0.4, 1.2, 32, 24, 8);
    let bumps = [(-0.5, 1.0, 0.55), (0.3, -1.0, 0.4), (0.95, 1.0, 0.3)];
    for p in m.vertices.iter_mut() {
        let rho = (p[1] * p[1] + p[2] * p[2]).sqrt();
        if rho < 1e-9 {
            continue;
        }
        let mut grow = 0.0;
        for &(x0, dir, h) in &bumps {
            let c = [x0, 0.4 * dir, 0.0];
            let d2 = (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
            grow += h * (-d2 / (0.22 * 0.22)).exp();
        }
        let s = (rho + grow) / rho;
        p[1] *= s;
        p[2] *= s;
    }
    m
}

fn errors(source: &Mesh, target: &Mesh, map: &[SurfacePoint]) -> Vec<f64> {
    let s = target.area().sqrt();
    (0..source.n_vertices())
        .map(|v| norm(sub(map[v].position(target), target.vertices[v])) / s)
        .collect()
}

fn check_map(source: &Mesh, target: &Mesh, what: &str) {
    let res = blended_intrinsic_map(
        source,
        target,
        &BimOptions::default(),
        &CancelToken::never(),
    )
    .unwrap();
    let e = errors(source, target, &res.map);
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    let within = e.iter().filter(|&&x| x <= 0.05).count() as f64 / e.len() as f64;
    eprintln!(
        "{what}: mean {mean:.4}, <=0.05: {within:.3}, info {:?}",
        res.info
    );
    assert!(mean < 0.03, "{what}: mean error {mean}");
    assert!(within > 0.85, "{what}: fraction within 0.05 = {within}");
    assert_eq!(res.info.flipped_faces, 0, "{what}: flipped faces");
    // continuity: images of the two ends of every edge stay close
    let s = target.area().sqrt();
    let topo = Topology::new(source);
    let worst_edge = topo
        .edges
        .iter()
        .map(|&[i, j]| {
            let d = norm(sub(
                res.map[i as usize].position(target),
                res.map[j as usize].position(target),
            ));
            d / s
        })
        .fold(0.0, f64::max);
    assert!(
        worst_edge < 0.1,
        "{what}: an edge is stretched to {worst_edge} √A"
    );
}

/// Ground truth is the identity on vertex ids (the copies keep the connectivity; BIM never
/// uses vertex ids). The shape is asymmetric, so the direct map is the only good answer and
/// errors are measured without allowing symmetric flips (Euclidean distance / √Area).
#[test]
fn bim_recovers_a_rigid_motion_and_an_isometric_bend() {
    let src = bumpy_capsule();
    let r = generate::rotation([0.3, -0.5, 0.8], 1.1);
    check_map(&src, &src.transformed(r, 1.0, [0.5, -2.0, 1.0]), "rigid");
    // Bent by 30 degrees (bend radius 6, capsule radius 0.4: strain <= 7 %).
    check_map(&src, &generate::bend_along_x(&src, 6.0), "bent");
}

/// A capsule with two equal bumps related by the half-turn `(x, y, z) -> (-x, -y, z)`:
/// the identity and the half-turn are equally good orientation-preserving maps.
fn half_turn_capsule() -> (Mesh, Vec<u32>) {
    let mut m = generate::capsule(0.4, 1.2, 32, 24, 8);
    for p in m.vertices.iter_mut() {
        let rho = (p[1] * p[1] + p[2] * p[2]).sqrt();
        if rho < 1e-9 {
            continue;
        }
        let mut grow = 0.0;
        for c in [[-0.5, 0.4, 0.0], [0.5, -0.4, 0.0]] {
            let d2 = (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
            grow += 0.5 * (-d2 / (0.22 * 0.22)).exp();
        }
        let s = (rho + grow) / rho;
        p[1] *= s;
        p[2] *= s;
    }
    let turn: Vec<u32> = m
        .vertices
        .iter()
        .map(|p| {
            let q = [-p[0], -p[1], p[2]];
            (0..m.n_vertices())
                .min_by(|&a, &b| {
                    norm(sub(m.vertices[a], q)).total_cmp(&norm(sub(m.vertices[b], q)))
                })
                .unwrap() as u32
        })
        .collect();
    (m, turn)
}

/// [`half_turn_capsule`], a rigidly moved copy of it, and its half turn.
fn moved_half_turn_capsule() -> (Mesh, Mesh, Vec<u32>) {
    let (m, turn) = half_turn_capsule();
    let target = m.transformed(
        generate::rotation([0.2, 0.9, -0.3], 0.7),
        1.0,
        [1.0, 0.0, 2.0],
    );
    (m, target, turn)
}

/// `map` with about 30 % of its entries replaced by random vertices (seeded).
fn with_random_entries(map: &[u32], seed: u64) -> Vec<u32> {
    let mut rng = crate::linalg::Rng::new(seed);
    let n = map.len();
    map.iter()
        .map(|&t| {
            if rng.below(10) < 3 {
                rng.below(n) as u32
            } else {
                t
            }
        })
        .collect()
}

/// On a shape with an orientation-preserving symmetry, plain BIM may return either of the
/// two good maps; a guide pointing at one of them (with 30 % of its entries replaced by
/// random vertices) gets that one, whichever plain BIM picked.
#[test]
fn a_noisy_guide_chooses_between_symmetric_maps() {
    let (m, target, turn) = moved_half_turn_capsule();
    let n = m.n_vertices();
    let sa = target.area().sqrt();
    let identity: Vec<u32> = (0..n as u32).collect();
    for (name, truth) in [("identity", &identity), ("half turn", &turn)] {
        let guide = with_random_entries(truth, 7);
        let res = blended_intrinsic_map_guided(
            &m,
            &target,
            &BimOptions::default(),
            &[&guide],
            &CancelToken::never(),
        )
        .unwrap();
        let mean = (0..n)
            .map(|v| {
                norm(sub(
                    res.map[v].position(&target),
                    target.vertices[truth[v] as usize],
                )) / sa
            })
            .sum::<f64>()
            / n as f64;
        eprintln!("{name}: mean {mean:.4}, info {:?}", res.info);
        assert!(res.info.guided);
        assert!(
            mean < 0.03,
            "{name}: mean error {mean} against the guided map"
        );
        assert_eq!(res.info.flipped_faces, 0, "{name}: flipped faces");
    }
    // A guide of the wrong length is refused with its sizes.
    let e = blended_intrinsic_map_guided(
        &m,
        &target,
        &BimOptions::default(),
        &[&identity, &identity[1..]],
        &CancelToken::never(),
    );
    assert!(
        matches!(&e, Err(BimError::InvalidGuide(r)) if r.contains(&format!("guide 1: {} entries", n - 1))),
        "{e:?}"
    );
}

/// A guide with a tear (the upper half of the capsule mapped by the identity, the lower half by
/// the half turn) cannot be followed as far by a continuous blend as a right guide: beside one
/// it is not the guide chosen. When a guided selection replaces plain BIM's, plain BIM's map is
/// returned too.
#[test]
fn a_torn_guide_loses_to_a_right_one_and_the_other_selections_are_kept_beside_a_switch() {
    let (m, target, turn) = moved_half_turn_capsule();
    let n = m.n_vertices();
    let sa = target.area().sqrt();
    let torn: Vec<u32> = (0..n)
        .map(|v| {
            if m.vertices[v][2] > 0.0 {
                v as u32
            } else {
                turn[v]
            }
        })
        .collect();
    let identity: Vec<u32> = (0..n as u32).collect();
    let never = CancelToken::never();
    let plain =
        blended_intrinsic_map_guided(&m, &target, &BimOptions::default(), &[], &never).unwrap();
    let err = |map: &[SurfacePoint], truth: &[u32]| {
        (0..n)
            .map(|v| {
                norm(sub(
                    map[v].position(&target),
                    target.vertices[truth[v] as usize],
                )) / sa
            })
            .sum::<f64>()
            / n as f64
    };
    // the right guide is the map plain BIM did not pick
    let right = if err(&plain.map, &identity) < err(&plain.map, &turn) {
        &turn
    } else {
        &identity
    };
    let noisy = with_random_entries(right, 11);
    let res = blended_intrinsic_map_guided(
        &m,
        &target,
        &BimOptions::default(),
        &[&torn, &noisy],
        &never,
    )
    .unwrap();
    eprintln!("both guides: {:?}", res.info);
    assert_eq!(res.info.guide_agreements.len(), 2);
    assert_eq!(res.info.guide_chosen, 1, "{:?}", res.info.guide_agreements);
    assert!(res.info.guide_agreements[0] < res.info.guide_agreements[1]);
    assert!(res.info.guide_switched);
    let mean = err(&res.map, right);
    assert!(
        mean < 0.03,
        "mean error {mean} against the right guide's map"
    );
    assert_eq!(res.selection, BimSelection::Guided(1));
    // plain BIM's map comes first among the alternatives; the torn guide's selection, when it
    // differs from both, after it; never the returned map again
    assert_eq!(res.alternatives[0].selection, BimSelection::Plain);
    assert_eq!(res.alternatives[0].map, plain.map);
    assert!(res.alternatives.len() <= 2);
    for alt in &res.alternatives[1..] {
        assert_eq!(alt.selection, BimSelection::Guided(0));
        assert_ne!(alt.map, res.map);
        assert_ne!(alt.map, plain.map);
    }
    assert_eq!(plain.selection, BimSelection::Plain);
    assert!(plain.alternatives.is_empty());
}
