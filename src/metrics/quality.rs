//! Area ratios, flipped triangles and edge stretch of a map (cheap continuity figures).
//!
//! With `P(i)` the 3-D position of `T(v_i)` on the target:
//! - area ratio of source face `(i, j, k)`:
//!   `rho_f = (|(P_j - P_i) x (P_k - P_i)| / 2 / area M) / (area_f / area N)`
//!   (the chordal mapped triangle; both areas normalised by their mesh's total area), over all
//!   faces, unweighted. Identity: 1 everywhere. A collapsed image gives 0.
//! - flipped: `<(P_j - P_i) x (P_k - P_i), n_T> < 0`, `n_T` the sum of the unit target face
//!   normals of the three image points' faces (collapsed images are not counted as flipped);
//! - edge stretch of source edge `(i, j)`: `(|P_i - P_j| / sqrt(area M)) / (|v_i - v_j| /
//!   sqrt(area N))`, over all unique edges of nonzero length (the same figure as
//!   `peers/eval_map.py`'s continuity).

use super::quantile;
use crate::mesh::{Mesh, MeshGeometry, SurfacePoint, add, cross, dot, norm, sub};
use serde::{Deserialize, Serialize};

/// Quantile levels reported for the area ratio.
pub const AREA_QUANTILES: [f64; 9] = [0.01, 0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 0.99];

/// Histogram of `log10(rho)` on `[-2, 2]` in 40 bins of 0.1; values outside fall in the end bins
/// (a collapsed face, rho = 0, is in the first).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Log10Histogram {
    /// The 41 bin edges.
    pub edges: Vec<f64>,
    /// Fraction of faces per bin (sums to 1).
    pub fraction: Vec<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct AreaRatio {
    /// `[q, rho quantile]` for q in [`AREA_QUANTILES`].
    pub quantiles: Vec<[f64; 2]>,
    pub histogram: Log10Histogram,
    /// Fraction of faces with rho > 10.
    pub frac_above_10: f64,
    /// Fraction of faces with rho < 1/10 (includes collapsed faces).
    pub frac_below_0_1: f64,
    /// Fraction of faces whose mapped normal opposes the target normal.
    pub frac_flipped: f64,
    /// Fraction of faces mapped to a zero-area triangle.
    pub frac_collapsed: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EdgeStretch {
    pub median: f64,
    pub p99: f64,
    /// Fraction of edges with stretch > 5.
    pub frac_above_5: f64,
}

/// Orientation of one image triangle `p` (the 3-D images of a source face's corners, in the
/// source face's order) against the reference normal `n_ref` (the sum of the target face normals
/// at the three image points): `Collapsed` for a zero cross product, else `Flipped` when
/// `<(p1 - p0) x (p2 - p0), n_ref> < 0`. The one flip test of the crate (metrics, untangling,
/// refinement).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Orientation {
    Fine,
    Flipped,
    Collapsed,
}

/// [`Orientation`] of the image triangle `p` against `n_ref`, with the triangle's doubled-area
/// normal `(p1 - p0) x (p2 - p0)`.
pub fn orientation(p: [[f64; 3]; 3], n_ref: [f64; 3]) -> (Orientation, [f64; 3]) {
    let c = cross(sub(p[1], p[0]), sub(p[2], p[0]));
    let o = if norm(c) == 0.0 {
        Orientation::Collapsed
    } else if dot(c, n_ref) < 0.0 {
        Orientation::Flipped
    } else {
        Orientation::Fine
    };
    (o, c)
}

/// The reference normal of [`orientation`] for the source face `tri`: the sum of the unit target
/// normals `target_normals` of the faces holding its corners' images.
pub fn reference_normal(
    tri: [u32; 3],
    map: &[SurfacePoint],
    target_normals: &[[f64; 3]],
) -> [f64; 3] {
    tri.iter().fold([0.0; 3], |s, &v| {
        add(s, target_normals[map[v as usize].face as usize])
    })
}

/// Per source face: is its image flipped ([`orientation`])? `pos` are the 3-D images of `map`.
pub fn flipped_faces(
    source: &Mesh,
    target_normals: &[[f64; 3]],
    map: &[SurfacePoint],
    pos: &[[f64; 3]],
) -> Vec<bool> {
    source
        .faces
        .iter()
        .map(|&tri| {
            let p = tri.map(|v| pos[v as usize]);
            orientation(p, reference_normal(tri, map, target_normals)).0 == Orientation::Flipped
        })
        .collect()
}

/// Per-face area ratios and flip flags (areas and normals from the meshes' geometry).
pub fn face_area_ratios(
    source: &MeshGeometry<'_>,
    target: &MeshGeometry<'_>,
    map: &[SurfacePoint],
) -> (Vec<f64>, Vec<bool>) {
    let an = source.area();
    let am = target.area();
    let tn = target.face_normals();
    let (source_areas, source, target) = (source.face_areas(), source.mesh(), target.mesh());
    let pos: Vec<[f64; 3]> = map.iter().map(|p| p.position(target)).collect();
    let mut rho = Vec::with_capacity(source.n_faces());
    let mut flip = Vec::with_capacity(source.n_faces());
    for (f, &tri) in source.faces.iter().enumerate() {
        let p = tri.map(|v| pos[v as usize]);
        let (o, c) = orientation(p, reference_normal(tri, map, tn));
        let mapped = 0.5 * norm(c) / am;
        let src = source_areas[f] / an;
        rho.push(if src > 0.0 { mapped / src } else { f64::NAN });
        flip.push(o == Orientation::Flipped);
    }
    (rho, flip)
}

/// Per-edge stretch over the unique edges of the source (`(edge, stretch)`, the source
/// topology's edges in their order: ascending `[i, j]`, `i < j`).
pub fn edge_stretches(
    source: &MeshGeometry<'_>,
    target: &MeshGeometry<'_>,
    map: &[SurfacePoint],
) -> Vec<([u32; 2], f64)> {
    let sn = source.area().sqrt();
    let sm = target.area().sqrt();
    let edges = &source.topology().edges;
    let (source, target) = (source.mesh(), target.mesh());
    let pos: Vec<[f64; 3]> = map.iter().map(|p| p.position(target)).collect();
    edges
        .iter()
        .filter_map(|&[a, b]| {
            let ls = norm(sub(
                source.vertices[a as usize],
                source.vertices[b as usize],
            )) / sn;
            (ls > 0.0).then(|| {
                let lm = norm(sub(pos[a as usize], pos[b as usize])) / sm;
                ([a, b], lm / ls)
            })
        })
        .collect()
}

/// Area-ratio and edge-stretch summaries of a (validated) map.
pub fn area_and_stretch(
    source: &MeshGeometry<'_>,
    target: &MeshGeometry<'_>,
    map: &[SurfacePoint],
) -> (AreaRatio, EdgeStretch) {
    let (rho, flip) = face_area_ratios(source, target, map);
    let nf = rho.len().max(1) as f64;
    let mut sorted: Vec<f64> = rho.iter().copied().filter(|r| !r.is_nan()).collect();
    sorted.sort_by(f64::total_cmp);
    let edges: Vec<f64> = (0..=40).map(|k| -2.0 + 0.1 * k as f64).collect();
    let mut counts = vec![0.0; 40];
    for &r in &sorted {
        let l = if r > 0.0 {
            r.log10()
        } else {
            f64::NEG_INFINITY
        };
        let b = ((l + 2.0) / 0.1).floor().clamp(0.0, 39.0) as usize;
        counts[b] += 1.0;
    }
    let ns = sorted.len().max(1) as f64;
    let area = AreaRatio {
        quantiles: AREA_QUANTILES
            .iter()
            .map(|&q| [q, quantile(&sorted, q)])
            .collect(),
        histogram: Log10Histogram {
            edges,
            fraction: counts.iter().map(|c| c / ns).collect(),
        },
        frac_above_10: sorted.iter().filter(|&&r| r > 10.0).count() as f64 / nf,
        frac_below_0_1: sorted.iter().filter(|&&r| r < 0.1).count() as f64 / nf,
        frac_flipped: flip.iter().filter(|&&f| f).count() as f64 / nf,
        frac_collapsed: sorted.iter().filter(|&&r| r == 0.0).count() as f64 / nf,
    };
    let mut st: Vec<f64> = edge_stretches(source, target, map)
        .into_iter()
        .map(|(_, s)| s)
        .collect();
    st.sort_by(f64::total_cmp);
    let stretch = EdgeStretch {
        median: quantile(&st, 0.5),
        p99: quantile(&st, 0.99),
        frac_above_5: st.iter().filter(|&&s| s > 5.0).count() as f64 / st.len().max(1) as f64,
    };
    (area, stretch)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;
    use crate::metrics::vertex_map_points;

    #[test]
    fn identity_and_similarity_have_unit_ratios() {
        let m = generate::torus(2.0, 0.6, 24, 12);
        let id: Vec<u32> = (0..m.n_vertices() as u32).collect();
        // The same connectivity scaled and rotated: normalised areas and lengths are unchanged.
        let t = m.transformed(
            generate::rotation([1.0, 2.0, 0.5], 0.7),
            3.5,
            [1.0, -2.0, 0.0],
        );
        let map = vertex_map_points(&t, &id).unwrap();
        let (rho, flip) = face_area_ratios(&MeshGeometry::new(&m), &MeshGeometry::new(&t), &map);
        assert!(rho.iter().all(|r| (r - 1.0).abs() < 1e-10));
        assert!(flip.iter().all(|f| !f));
        let (a, e) = area_and_stretch(&MeshGeometry::new(&m), &MeshGeometry::new(&t), &map);
        assert!(a.quantiles.iter().all(|[_, v]| (v - 1.0).abs() < 1e-10));
        assert_eq!(
            (a.frac_above_10, a.frac_below_0_1, a.frac_flipped),
            (0.0, 0.0, 0.0)
        );
        assert!((a.histogram.fraction.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!((e.p99 - 1.0).abs() < 1e-10 && (e.median - 1.0).abs() < 1e-10);
        assert_eq!(e.frac_above_5, 0.0);
    }

    #[test]
    fn mirror_map_flips_every_triangle() {
        // x -> (-x, y, z) of a symmetric sphere as a vertex map onto itself reverses orientation.
        let m = generate::icosphere(2);
        let n = m.n_vertices();
        let mirror: Vec<u32> = (0..n)
            .map(|i| {
                let [x, y, z] = m.vertices[i];
                (0..n)
                    .min_by(|&a, &b| {
                        let d = |v: usize| norm(sub(m.vertices[v], [-x, y, z]));
                        d(a).total_cmp(&d(b))
                    })
                    .unwrap() as u32
            })
            .collect();
        let map = vertex_map_points(&m, &mirror).unwrap();
        let g = MeshGeometry::new(&m);
        let (a, _) = area_and_stretch(&g, &g, &map);
        assert_eq!(a.frac_flipped, 1.0);
    }

    #[test]
    fn a_torn_region_shows_in_area_ratios_and_edge_stretch() {
        // Identity on a sphere except a cap (z > 0.6) that is rotated by 180 degrees about x:
        // the cap's border tears. Triangles and edges straddling the border must stand out, the
        // inside of the cap and the rest must not.
        let m = generate::icosphere(4);
        let n = m.n_vertices();
        let rot = generate::rotation([1.0, 0.0, 0.0], std::f64::consts::PI);
        let in_cap = |v: usize| m.vertices[v][2] > 0.6;
        let torn: Vec<u32> = (0..n)
            .map(|i| {
                if !in_cap(i) {
                    return i as u32;
                }
                let p = m.vertices[i];
                let q = [0, 1, 2].map(|r| dot(rot[r], p));
                (0..n)
                    .min_by(|&a, &b| {
                        norm(sub(m.vertices[a], q)).total_cmp(&norm(sub(m.vertices[b], q)))
                    })
                    .unwrap() as u32
            })
            .collect();
        let map = vertex_map_points(&m, &torn).unwrap();
        let g = MeshGeometry::new(&m);
        let (rho, _) = face_area_ratios(&g, &g, &map);
        let (a, e) = area_and_stretch(&g, &g, &map);
        let straddle: Vec<bool> = m
            .faces
            .iter()
            .map(|t| {
                let c = t.iter().filter(|&&v| in_cap(v as usize)).count();
                c > 0 && c < 3
            })
            .collect();
        let n_straddle = straddle.iter().filter(|&&s| s).count();
        assert!(n_straddle > 20);
        for (f, &r) in rho.iter().enumerate() {
            if straddle[f] {
                assert!(r > 10.0, "torn face {f} has ratio {r}");
            } else if !m.faces[f].iter().any(|&v| in_cap(v as usize)) {
                assert!((r - 1.0).abs() < 1e-12);
            }
        }
        assert!(a.frac_above_10 >= n_straddle as f64 / m.n_faces() as f64 - 1e-12);
        assert!(
            e.frac_above_5 > 0.01,
            "stretch>5 fraction {}",
            e.frac_above_5
        );
        for ([i, j], s) in edge_stretches(&g, &g, &map) {
            if in_cap(i as usize) != in_cap(j as usize) {
                assert!(s > 5.0, "torn edge {i}-{j} stretch {s}");
            } else if !in_cap(i as usize) {
                assert!((s - 1.0).abs() < 1e-12);
            }
        }
    }
}
