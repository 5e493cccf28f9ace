use super::*;
use crate::mesh::generate;

fn identity(m: &Mesh) -> Vec<SurfacePoint> {
    let t = Topology::new(m);
    (0..m.n_vertices() as u32)
        .map(|v| SurfacePoint::at_vertex(m, &t.vertex_faces, v).unwrap())
        .collect()
}

/// Deterministic value in [-1, 1) for (i, salt).
fn noise(i: usize, salt: u64) -> f64 {
    let mut z = (i as u64)
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(salt.wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z ^= z >> 31;
    z = z.wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 29;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// Every image of `target` vertex v pushed by `amp` mean edge lengths in a pseudo-random
/// direction and projected back on the target (`target` and `source` share connectivity).
fn noisy_map(source: &Mesh, target: &Mesh, amp: f64, salt: u64) -> Vec<SurfacePoint> {
    let (gs, gt) = (MeshGeometry::new(source), MeshGeometry::new(target));
    let ctx = Ctx::new(&gs, &gt);
    let topo = gt.topology();
    let h = target.area().sqrt() / (target.n_faces() as f64).sqrt() * 1.5;
    (0..target.n_vertices())
        .map(|v| {
            let d = [noise(v, salt), noise(v, salt + 1), noise(v, salt + 2)];
            let x = add(target.vertices[v], scale(d, amp * h));
            ctx.project(x, &topo.vertex_faces[v]).unwrap()
        })
        .collect()
}

fn valid(target: &Mesh, map: &[SurfacePoint]) -> bool {
    map.iter().all(|p| {
        (p.face as usize) < target.n_faces()
            && p.bary.iter().all(|&b| b >= -1e-12)
            && (p.bary.iter().sum::<f64>() - 1.0).abs() < 1e-12
    })
}

#[test]
fn closest_point_on_a_triangle() {
    let (a, b, c) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
    let inside = closest_on_triangle([0.2, 0.3, 1.0], a, b, c);
    assert!((0..3).all(|i| (inside[i] - [0.5, 0.2, 0.3][i]).abs() < 1e-12));
    assert_eq!(
        closest_on_triangle([-1.0, -1.0, 0.0], a, b, c),
        [1.0, 0.0, 0.0]
    );
    let e = closest_on_triangle([1.0, 1.0, 0.0], a, b, c);
    assert!((e[1] - 0.5).abs() < 1e-12 && (e[2] - 0.5).abs() < 1e-12);
}

/// The linear programme's optimum is the best of a dense grid (and not above it).
#[test]
fn max_min_matches_a_grid_search() {
    for salt in 0..20u64 {
        let mut rows: Vec<[f64; 4]> = (0..6)
            .map(|i| {
                let j = i + 10 * salt as usize;
                [noise(j, 1), noise(j, 2), 1.0, noise(j, 3)]
            })
            .collect();
        rows.extend([
            [1.0, 0.0, 0.0, 2.0],
            [-1.0, 0.0, 0.0, 2.0],
            [0.0, 1.0, 0.0, 2.0],
            [0.0, -1.0, 0.0, 2.0],
        ]);
        let (x, t) = max_min(&rows).unwrap();
        let f = |x: [f64; 2]| {
            rows[..6]
                .iter()
                .map(|r| r[0] * x[0] + r[1] * x[1] + r[3])
                .fold(f64::INFINITY, f64::min)
        };
        assert!((f(x) - t).abs() < 1e-9, "t* {t} but min at x* {}", f(x));
        let mut grid = f64::NEG_INFINITY;
        for i in 0..=400 {
            for j in 0..=400 {
                let y = [-2.0 + 0.01 * i as f64, -2.0 + 0.01 * j as f64];
                grid = grid.max(f(y));
            }
        }
        assert!(t >= grid - 1e-12 && t - grid < 0.02, "t* {t}, grid {grid}");
    }
}

/// The identity of a sphere with a few vertices' images moved past a neighbour (local folds):
/// untangling removes every flipped face and leaves the vertices far from them alone.
#[test]
fn local_folds_are_removed_and_the_rest_is_untouched() {
    let m = generate::icosphere(3);
    let g = MeshGeometry::new(&m);
    let ctx = Ctx::new(&g, &g);
    let topo = g.topology();
    let mut map = identity(&m);
    for &v in &[10usize, 200, 400] {
        let u = topo.edges.iter().find(|e| e[0] as usize == v).unwrap()[1] as usize;
        let (pv, pu) = (m.vertices[v], m.vertices[u]);
        let x = add(pu, scale(sub(pu, pv), 0.6));
        map[v] = ctx.project(x, &topo.vertex_faces[u]).unwrap();
    }
    let before = map.clone();
    let info = untangle(
        &MeshGeometry::new(&m),
        &MeshGeometry::new(&m),
        &mut map,
        &UntangleOptions::default(),
    );
    assert!(info.flipped_before > 0);
    assert_eq!(info.flipped_after, 0, "{info:?}");
    assert!(valid(&m, &map));
    let moved: Vec<usize> = (0..m.n_vertices())
        .filter(|&v| map[v] != before[v])
        .collect();
    assert!(!moved.is_empty() && moved.len() <= 30, "{moved:?}");
    // an unfolded map is left as it is
    let mut id = identity(&m);
    let info = untangle(
        &MeshGeometry::new(&m),
        &MeshGeometry::new(&m),
        &mut id,
        &UntangleOptions::default(),
    );
    assert_eq!((info.flipped_before, info.moves), (0, 0));
    assert_eq!(id, identity(&m));
}

/// A map onto an ellipsoid with every image jittered by about an edge length folds many faces;
/// the untangler unfolds them with points that stay valid surface points of the target, and
/// with every pass budget the count never rises.
#[test]
fn a_jittered_map_onto_an_ellipsoid_is_unfolded() {
    let source = generate::icosphere(3);
    let target = generate::ellipsoid(3, [1.3, 0.9, 0.7]);
    let noisy = noisy_map(&source, &target, 0.7, 7);
    let before = flipped_faces(&source, &target, &noisy).len();
    assert!(
        before > source.n_faces() / 50,
        "{before} of {} faces flipped",
        source.n_faces()
    );
    let mut last = before;
    for passes in [1, 2, 5, 20] {
        let mut map = noisy.clone();
        let opts = UntangleOptions {
            passes,
            ..Default::default()
        };
        let info = untangle(
            &MeshGeometry::new(&source),
            &MeshGeometry::new(&target),
            &mut map,
            &opts,
        );
        eprintln!("passes {passes}: {info:?}");
        assert_eq!(info.flipped_before, before);
        assert_eq!(
            info.flipped_after,
            flipped_faces(&source, &target, &map).len()
        );
        assert!(info.flipped_after <= last, "{info:?} after {last}");
        assert!(valid(&target, &map));
        last = info.flipped_after;
    }
    assert_eq!(last, 0, "{before} flipped faces, {last} left");
}

/// Whatever the input (here images jittered by up to three edge lengths, heavily folded), the
/// untangler never increases the number of flipped faces.
#[test]
fn untangling_never_increases_flips() {
    let m = generate::icosphere(2);
    for (amp, salt) in [(1.5, 1u64), (3.0, 2), (3.0, 3)] {
        let mut map = noisy_map(&m, &m, amp, salt);
        let before = flipped_faces(&m, &m, &map).len();
        let info = untangle(
            &MeshGeometry::new(&m),
            &MeshGeometry::new(&m),
            &mut map,
            &UntangleOptions::default(),
        );
        assert_eq!(info.flipped_before, before);
        assert!(info.flipped_after <= before, "amp {amp}: {info:?}");
        assert!(valid(&m, &map));
    }
}

/// A mirrored cap (x -> -x for z > 0.8, the identity elsewhere) is flipped as a whole: the
/// widening passes and the region rounds unfold it, and with the identity as reference map
/// nothing is left flipped either. Points far from the cap are untouched.
#[test]
fn a_mirrored_cap_is_re_embedded() {
    let m = generate::icosphere(3);
    let g = MeshGeometry::new(&m);
    let ctx = Ctx::new(&g, &g);
    let topo = g.topology();
    let id = identity(&m);
    let cap = |v: usize| m.vertices[v][2] > 0.8;
    let mirrored: Vec<SurfacePoint> = (0..m.n_vertices())
        .map(|v| {
            if !cap(v) {
                return id[v];
            }
            let [x, y, z] = m.vertices[v];
            let q = [-x, y, z];
            let w = (0..m.n_vertices())
                .min_by(|&a, &b| {
                    norm(sub(m.vertices[a], q)).total_cmp(&norm(sub(m.vertices[b], q)))
                })
                .unwrap();
            ctx.project(q, &topo.vertex_faces[w]).unwrap()
        })
        .collect();
    let before = flipped_faces(&m, &m, &mirrored).len();
    assert!(before > 30, "{before}");
    let no_regions = UntangleOptions {
        rounds: 0,
        ..Default::default()
    };
    let mut a = mirrored.clone();
    let local = untangle(
        &MeshGeometry::new(&m),
        &MeshGeometry::new(&m),
        &mut a,
        &no_regions,
    );
    let mut b = mirrored.clone();
    let full = untangle(
        &MeshGeometry::new(&m),
        &MeshGeometry::new(&m),
        &mut b,
        &UntangleOptions::default(),
    );
    eprintln!("passes only: {local:?}; with regions: {full:?}");
    assert!(full.flipped_after <= local.flipped_after && local.flipped_after < before / 10);
    assert_eq!(full.flipped_after, 0, "{full:?}");
    assert!(valid(&m, &b));
    assert!((0..m.n_vertices()).all(|v| m.vertices[v][2] > 0.5 || b[v] == id[v]));
    let mut c = mirrored.clone();
    let with_ref = untangle_with_reference(
        &MeshGeometry::new(&m),
        &MeshGeometry::new(&m),
        &mut c,
        Some(&id),
        &UntangleOptions::default(),
    );
    eprintln!("with the identity as reference: {with_ref:?}");
    assert_eq!(with_ref.flipped_after, 0, "{with_ref:?}");
    assert!(valid(&m, &c));
}

/// The barrier-constrained step takes a proposal only where it flips no more faces of the
/// vertex's ring: from the (unflipped) identity towards heavily jittered proposals nothing ends
/// flipped, mildly jittered ones are mostly taken, and every point is its old one or its
/// proposal; from a folded map towards the identity the flips never increase.
#[test]
fn moves_without_new_flips_never_add_a_flip() {
    let m = generate::icosphere(3);
    let g = MeshGeometry::new(&m);
    let id = identity(&m);
    for (amp, salt) in [(0.2, 4u64), (3.0, 5)] {
        let proposals = noisy_map(&m, &m, amp, salt);
        let mut map = id.clone();
        let moved = move_without_new_flips(&g, &g, &mut map, &proposals);
        assert!(flipped_faces(&m, &m, &map).is_empty(), "amp {amp}");
        assert!(valid(&m, &map));
        assert!(
            (0..map.len()).all(|v| map[v] == id[v] || map[v] == proposals[v]),
            "amp {amp}"
        );
        let changed = (0..map.len()).filter(|&v| proposals[v] != id[v]).count();
        assert_eq!(moved, (0..map.len()).filter(|&v| map[v] != id[v]).count());
        if amp < 1.0 {
            assert!(moved * 10 > changed * 9, "amp {amp}: {moved} of {changed}");
        }
    }
    let mut map = noisy_map(&m, &m, 3.0, 6);
    let before = flipped_faces(&m, &m, &map).len();
    assert!(before > 0);
    let moved = move_without_new_flips(&g, &g, &mut map, &id);
    assert!(moved > 0);
    assert!(flipped_faces(&m, &m, &map).len() <= before);
    // a proposal list of the wrong length moves nothing
    assert_eq!(move_without_new_flips(&g, &g, &mut map, &id[1..]), 0);
}

/// A crumpled cap (the images of the vertices with z > 0.6 scattered by 3 edge lengths) is
/// left to the region step (no passes): the full fill and the lightest fill that unfolds as
/// well (`light_fills`) both unfold it, and the light one keeps the points closer to their input.
#[test]
fn light_fills_unfold_as_well_and_move_less() {
    let m = generate::icosphere(3);
    let g = MeshGeometry::new(&m);
    let id = identity(&m);
    let noisy = noisy_map(&m, &m, 3.0, 11);
    let crumpled: Vec<SurfacePoint> = (0..m.n_vertices())
        .map(|v| {
            if m.vertices[v][2] > 0.6 {
                noisy[v]
            } else {
                id[v]
            }
        })
        .collect();
    let before = flipped_faces(&m, &m, &crumpled).len();
    let run = |light_fills: bool| {
        let mut map = crumpled.clone();
        let info = untangle(
            &g,
            &g,
            &mut map,
            &UntangleOptions {
                passes: 0,
                light_fills,
                ..Default::default()
            },
        );
        let moved: f64 = (0..m.n_vertices())
            .map(|v| norm(sub(map[v].position(&m), crumpled[v].position(&m))))
            .sum();
        assert!(valid(&m, &map));
        (info, moved)
    };
    let (full, moved_full) = run(false);
    let (light, moved_light) = run(true);
    eprintln!(
        "{before} flipped; full: {full:?} moved {moved_full}; light: {light:?} moved {moved_light}"
    );
    assert!(full.regions > 0 && light.regions > 0);
    assert!(full.flipped_after < before / 2 && light.flipped_after <= full.flipped_after);
    assert!(moved_light < moved_full);
}
