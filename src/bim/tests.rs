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

/// On a shape with an orientation-preserving symmetry, plain BIM may return either of the
/// two good maps; a guide pointing at one of them (with 30 % of its entries replaced by
/// random vertices) gets that one, whichever plain BIM picked.
#[test]
fn a_noisy_guide_chooses_between_symmetric_maps() {
    let (m, turn) = half_turn_capsule();
    let target = m.transformed(
        generate::rotation([0.2, 0.9, -0.3], 0.7),
        1.0,
        [1.0, 0.0, 2.0],
    );
    let n = m.n_vertices();
    let sa = target.area().sqrt();
    let identity: Vec<u32> = (0..n as u32).collect();
    for (name, truth) in [("identity", &identity), ("half turn", &turn)] {
        let mut rng = crate::linalg::Rng::new(7);
        let guide: Vec<u32> = truth
            .iter()
            .map(|&t| {
                if rng.below(10) < 3 {
                    rng.below(n) as u32
                } else {
                    t
                }
            })
            .collect();
        let res = blended_intrinsic_map_guided(
            &m,
            &target,
            &BimOptions::default(),
            Some(&guide),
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
        Some(&identity[1..]),
        &CancelToken::never(),
    );
    assert!(
        matches!(&e, Err(BimError::InvalidGuide(r)) if r.contains(&format!("{}", n - 1))),
        "{e:?}"
    );
}

#[test]
fn pinched_vertex_is_split() {
    // Two spheres glued at one vertex: Euler characteristic 3; splitting restores 4.
    let a = generate::icosphere(1);
    let n = a.n_vertices() as u32;
    let top = a.vertices[0];
    let mut v = a.vertices.clone();
    v.extend(a.vertices[1..].iter().map(|p| {
        [
            -p[0] + 2.0 * top[0],
            -p[1] + 2.0 * top[1],
            -p[2] + 2.0 * top[2],
        ]
    }));
    let mut f = a.faces.clone();
    // mirrored copy: reverse orientation to stay outward; its vertex 0 is glued to vertex 0
    f.extend(a.faces.iter().map(|t| {
        let m = |u: u32| if u == 0 { 0 } else { u + n - 1 };
        [m(t[0]), m(t[2]), m(t[1])]
    }));
    let glued = Mesh::new(v, f);
    let topo = Topology::new(&glued);
    let chi =
        |m: &Mesh, t: &Topology| m.n_vertices() as i64 - t.n_edges() as i64 + m.n_faces() as i64;
    assert_eq!(chi(&glued, &topo), 3);
    let (split, k) = split_pinched_vertices(&glued, &topo);
    assert_eq!(k, 1);
    assert_eq!(chi(&split, &Topology::new(&split)), 4);
    assert_eq!(split.faces.len(), glued.faces.len());
}

#[test]
fn bim_refuses_non_genus_zero_and_honours_cancel() {
    let torus = generate::torus(2.0, 0.5, 24, 12);
    let sphere = generate::icosphere(2);
    let e = blended_intrinsic_map(
        &torus,
        &sphere,
        &BimOptions::default(),
        &CancelToken::never(),
    );
    assert!(
        matches!(e, Err(BimError::NotGenusZero { mesh: "source", .. })),
        "{e:?}"
    );
    let rect = generate::rectangle(1.0, 1.0, 4, 4);
    let e = blended_intrinsic_map(
        &sphere,
        &rect,
        &BimOptions::default(),
        &CancelToken::never(),
    );
    assert!(
        matches!(e, Err(BimError::NotGenusZero { mesh: "target", .. })),
        "{e:?}"
    );
    let src = bumpy_capsule();
    let stop = CancelToken::new();
    stop.cancel();
    let e = blended_intrinsic_map(&src, &src, &BimOptions::default(), &stop);
    assert!(matches!(e, Err(BimError::Canceled(_))), "{e:?}");
}
