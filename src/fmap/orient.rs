//! Orientation-preserving term (Ren, Poulenard, Wonka, Ovsjanikov 2018; pyFM's `w_orient`).
//!
//! For a function f on a mesh, `Op_f(g) = <n x grad f, grad g>` (per face, P1 gradients, `n` the
//! unit face normal, outward), brought to vertices by lumped barycentric areas; in a basis
//! `O_f = Phi^T A Op_f Phi` (k x k), i.e.
//! `O_f[r, j] = sum_t (a_t / 3) (sum_{u in t} Phi[u, r]) (<n x grad f, grad Phi_j>)_t`.
//! For an orientation-preserving isometry T : N -> M with `f_N = f_M o T` and the pull-back
//! `C = C_T` (k_N x k_M, DESIGN.md §1), `O_{f_N} C = C O_{f_M}`; for an orientation-reversing one
//! `O_{f_N} C = -C O_{f_M}` (tested on a mirror symmetry). The term
//! `w sum_f || C O_{f_M} - O_{f_N} C ||_F^2` penalises the reversing (left/right swapped)
//! solutions that intrinsic descriptors cannot tell apart.
//!
//! It couples the rows of C, so [`estimate_oriented`] solves Eq. (1) plus this term as one dense
//! (k_N k_M) x (k_N k_M) system: for small fits only (the ZoomOut initialisation, k <= 60).

use super::FmapError;
use super::estimate::{EstimateInfo, EstimateOptions};
use crate::mesh::{Mesh, cross, dot, norm, scale, sub};
use crate::spectral::Eigenbasis;
use faer::{Accum, Mat, MatRef, Par};
use rayon::prelude::*;

/// Largest k_N k_M accepted by [`estimate_oriented`] (dense system of that size).
pub const MAX_UNKNOWNS: usize = 3600;

/// `O_f` (k x k) for every column f of `values` (n x q), in the first k basis functions.
pub fn orientation_operators(
    mesh: &Mesh,
    basis: &Eigenbasis,
    k: usize,
    values: MatRef<'_, f64>,
) -> Vec<Mat<f64>> {
    let nf = mesh.n_faces();
    let phi = basis.evecs.subcols(0, k);
    // Per face: hat-function gradients b_i = n x e_i / (2a) (e_i the edge opposite corner i),
    // and (a_t / 3) * (sum of the three rows of Phi).
    let mut grads = Vec::with_capacity(nf);
    let mut normals = Vec::with_capacity(nf);
    let mut phi_sum = Mat::<f64>::zeros(nf, k);
    for (t, f) in mesh.faces.iter().enumerate() {
        let p = f.map(|v| mesh.vertices[v as usize]);
        let ns = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        let a2 = norm(ns);
        let (n, inv) = if a2 > 0.0 {
            (scale(ns, 1.0 / a2), 1.0 / a2)
        } else {
            ([0.0; 3], 0.0)
        };
        let b = [0, 1, 2].map(|i| scale(cross(n, sub(p[(i + 2) % 3], p[(i + 1) % 3])), inv));
        grads.push(b);
        normals.push(n);
        let w = a2 / 6.0; // a_t / 3
        for r in 0..k {
            phi_sum[(t, r)] =
                w * (phi[(f[0] as usize, r)] + phi[(f[1] as usize, r)] + phi[(f[2] as usize, r)]);
        }
    }
    (0..values.ncols())
        .into_par_iter()
        .map(|c| {
            let f = values.col(c);
            // G[t, j] = sum_i w_{t,i} Phi[v_i, j], w_{t,i} = <n x grad f, b_i>.
            let mut g = Mat::<f64>::zeros(nf, k);
            for (t, tri) in mesh.faces.iter().enumerate() {
                let b = &grads[t];
                let mut gf = [0.0; 3];
                for i in 0..3 {
                    gf = crate::mesh::add(gf, scale(b[i], f[tri[i] as usize]));
                }
                let jg = cross(normals[t], gf);
                let w = [0, 1, 2].map(|i| dot(jg, b[i]));
                for j in 0..k {
                    g[(t, j)] = w[0] * phi[(tri[0] as usize, j)]
                        + w[1] * phi[(tri[1] as usize, j)]
                        + w[2] * phi[(tri[2] as usize, j)];
                }
            }
            let mut o = Mat::zeros(k, k);
            faer::linalg::matmul::matmul(
                o.as_mut(),
                Accum::Replace,
                phi_sum.transpose(),
                g.as_ref(),
                1.0,
                Par::Seq,
            );
            o
        })
        .collect()
}

/// Eq. (1) plus `w_eff sum_f ||C O_M[f] - O_N[f] C||_F^2`, solved as one dense SPD system in
/// `vec(C)` (column-major). `w_eff = orient_weight * tr(A_M D^2 A_M^T) / sum_f ||O_M[f]||_F^2`,
/// so that `orient_weight = 1` gives the operators the weight of the descriptors. With
/// `orient_weight = 0` it equals [`super::estimate`] (tested). `ops_source` / `ops_target` are
/// k_N x k_N / k_M x k_M, one pair per descriptor used.
#[allow(clippy::too_many_arguments)]
pub fn estimate_oriented(
    a_source: MatRef<'_, f64>,
    a_target: MatRef<'_, f64>,
    evals_source: &[f64],
    evals_target: &[f64],
    ops_source: &[Mat<f64>],
    ops_target: &[Mat<f64>],
    opts: &EstimateOptions,
    orient_weight: f64,
) -> Result<(Mat<f64>, EstimateInfo), FmapError> {
    let (kn, km, q) = (a_source.nrows(), a_target.nrows(), a_source.ncols());
    if kn * km > MAX_UNKNOWNS {
        return Err(FmapError::InvalidOption(format!(
            "the orientation term needs a dense system of {kn} x {km} unknowns (at most {MAX_UNKNOWNS})"
        )));
    }
    if a_target.ncols() != q || evals_source.len() != kn || evals_target.len() != km {
        return Err(FmapError::Shape(
            "coefficients and eigenvalues do not match".into(),
        ));
    }
    if ops_source.len() != ops_target.len()
        || ops_source
            .iter()
            .any(|o| o.nrows() != kn || o.ncols() != kn)
        || ops_target
            .iter()
            .any(|o| o.nrows() != km || o.ncols() != km)
    {
        return Err(FmapError::Shape(format!(
            "orientation operators must be {kn} x {kn} (source) and {km} x {km} (target), as many on both sides"
        )));
    }
    if !(orient_weight.is_finite() && orient_weight >= 0.0) {
        return Err(FmapError::InvalidOption(format!(
            "orientation weight must be finite and >= 0, got {orient_weight}"
        )));
    }
    let d2: Vec<f64> = match &opts.weights {
        Some(w) if w.len() != q => {
            return Err(FmapError::WeightsLength {
                expected: q,
                found: w.len(),
            });
        }
        Some(w) => w.iter().map(|x| x * x).collect(),
        None => vec![1.0; q],
    };
    let sc = evals_source
        .iter()
        .chain(evals_target)
        .fold(0.0f64, |m, &l| m.max(l.abs()));
    let s = if sc > 0.0 { 1.0 / sc } else { 1.0 };
    let ln: Vec<f64> = evals_source.iter().map(|l| l * s).collect();
    let lm: Vec<f64> = evals_target.iter().map(|l| l * s).collect();
    let am_d = Mat::from_fn(km, q, |i, j| a_target[(i, j)] * d2[j]);
    let g = &am_d * a_target.transpose(); // km x km
    let r = &am_d * a_source.transpose(); // km x kn
    let trace: f64 = (0..km).map(|j| g[(j, j)]).sum();
    let op_energy: f64 = ops_target.iter().map(|o| o.squared_norm_l2()).sum();
    let w = if op_energy > 0.0 {
        orient_weight * trace / op_energy
    } else {
        0.0
    };
    let nu = kn * km;
    let idx = |i: usize, j: usize| j * kn + i;
    let mut h = Mat::<f64>::zeros(nu, nu);
    // Data: G (x) I_N; commutativity: diagonal.
    for j in 0..km {
        for jp in 0..km {
            for i in 0..kn {
                h[(idx(i, j), idx(i, jp))] += g[(j, jp)];
            }
        }
    }
    let ridge = 1e-12 * (trace / km as f64).max(f64::MIN_POSITIVE);
    for j in 0..km {
        for i in 0..kn {
            h[(idx(i, j), idx(i, j))] += opts.alpha * (lm[j] - ln[i]).powi(2) + ridge;
        }
    }
    // Orientation: (O_M O_M^T) (x) I + I (x) (O_N^T O_N) - O_M (x) O_N - O_M^T (x) O_N^T.
    if w > 0.0 {
        let mut s1 = Mat::<f64>::zeros(km, km);
        let mut s2 = Mat::<f64>::zeros(kn, kn);
        for (on, om) in ops_source.iter().zip(ops_target) {
            s1 += om * om.transpose();
            s2 += on.transpose() * on;
            for j in 0..km {
                for jp in 0..km {
                    let (a, b) = (om[(j, jp)], om[(jp, j)]);
                    for ip in 0..kn {
                        let col = idx(ip, jp);
                        for i in 0..kn {
                            h[(idx(i, j), col)] -= w * (a * on[(i, ip)] + b * on[(ip, i)]);
                        }
                    }
                }
            }
        }
        for j in 0..km {
            for jp in 0..km {
                for i in 0..kn {
                    h[(idx(i, j), idx(i, jp))] += w * s1[(j, jp)];
                }
            }
            for i in 0..kn {
                for ip in 0..kn {
                    h[(idx(i, j), idx(ip, j))] += w * s2[(i, ip)];
                }
            }
        }
    }
    let mut rhs = Mat::from_fn(nu, 1, |p, _| r[(p / kn, p % kn)]);
    super::estimate::solve_spd(h, rhs.as_mut())
        .map_err(|_| FmapError::NotPositiveDefinite { row: 0 })?;
    let c = Mat::from_fn(kn, km, |i, j| rhs[(idx(i, j), 0)]);
    if let Some(p) = (0..nu).find(|&p| !rhs[(p, 0)].is_finite()) {
        return Err(FmapError::NonFinite(format!(
            "C entry ({}, {})",
            p % kn,
            p / kn
        )));
    }
    let res = &c * a_target - a_source;
    let dres: f64 = (0..q)
        .map(|j| d2[j] * (0..kn).map(|i| res[(i, j)].powi(2)).sum::<f64>())
        .sum();
    let mut cres = 0.0;
    for j in 0..km {
        for i in 0..kn {
            cres += (c[(i, j)] * (lm[j] - ln[i])).powi(2);
        }
    }
    Ok((
        c,
        EstimateInfo {
            k_source: kn,
            k_target: km,
            descriptors: q,
            descriptor_residual: dres.sqrt(),
            commutativity_residual: cres.sqrt(),
            eigenvalue_scale: if sc > 0.0 { sc } else { 1.0 },
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cancel::CancelToken;
    use crate::fmap::tests::basis;
    use crate::fmap::{estimate, pointmap_to_fmap};

    /// Vertex of `m` nearest to each vertex's mirror image `(-x, y, z)`.
    fn mirror_map(m: &Mesh) -> Vec<u32> {
        m.vertices
            .iter()
            .map(|p| {
                let q = [-p[0], p[1], p[2]];
                (0..m.n_vertices())
                    .min_by(|&a, &b| {
                        let da = norm(sub(m.vertices[a], q));
                        let db = norm(sub(m.vertices[b], q));
                        da.total_cmp(&db)
                    })
                    .unwrap() as u32
            })
            .collect()
    }

    #[test]
    fn a_mirror_anticommutes_with_the_orientation_operator() {
        // An ellipsoid from the subdivided icosahedron: its triangulation (not only its vertex
        // set) is symmetric under the reflection x -> -x, which reverses orientation; f is
        // invariant under it. Cut the basis at a spectral gap so that the mirror preserves it.
        let m = crate::mesh::generate::ellipsoid(2, [1.0, 0.8, 0.6]);
        let b = basis(&m, 16);
        let k = crate::fmap::tests::k_at_gap(&b.evals, 14);
        let b = b.truncated(k);
        let s = mirror_map(&m);
        let d_mirror: f64 = (0..m.n_vertices())
            .map(|i| {
                let (p, q) = (m.vertices[i], m.vertices[s[i] as usize]);
                norm(sub([-p[0], p[1], p[2]], q))
            })
            .fold(0.0, f64::max);
        assert!(
            d_mirror < 1e-12,
            "the mesh is not mirror-symmetric: {d_mirror}"
        );
        let cs = pointmap_to_fmap(&s, &b, &b, k, k).unwrap();
        let f = Mat::from_fn(m.n_vertices(), 1, |i, _| {
            let p = m.vertices[i];
            p[1] + 0.5 * p[2] * p[2] + p[0] * p[0] * p[1]
        });
        let o = &orientation_operators(&m, &b, k, f.as_ref())[0];
        let on = o.norm_l2();
        assert!(on > 1e-2, "operator is ~0: {on}");
        let anti = (&cs * o + o * &cs).norm_l2();
        let comm = (&cs * o - o * &cs).norm_l2();
        assert!(anti < 1e-9 * on, "C_S O + O C_S = {anti} (|O| = {on})");
        assert!(comm > 0.5 * on, "C_S O - O C_S = {comm} (|O| = {on})");
        // The orientation-preserving rotation by pi about the y axis (x, z -> -x, -z) commutes.
        let r: Vec<u32> = m
            .vertices
            .iter()
            .map(|p| {
                let q = [-p[0], p[1], -p[2]];
                (0..m.n_vertices())
                    .min_by(|&a, &c| {
                        norm(sub(m.vertices[a], q)).total_cmp(&norm(sub(m.vertices[c], q)))
                    })
                    .unwrap() as u32
            })
            .collect();
        let cr = pointmap_to_fmap(&r, &b, &b, k, k).unwrap();
        let f2 = Mat::from_fn(m.n_vertices(), 1, |i, _| {
            let p = m.vertices[i];
            p[1] + 0.5 * p[2] * p[2] + p[0] * p[2]
        });
        let o2 = &orientation_operators(&m, &b, k, f2.as_ref())[0];
        let c2 = (&cr * o2 - o2 * &cr).norm_l2();
        assert!(c2 < 1e-9 * o2.norm_l2(), "C_R O - O C_R = {c2}");
        assert!((&cr * o2 + o2 * &cr).norm_l2() > 0.5 * o2.norm_l2());
    }

    /// Pseudo-random matrix with entries in [-1, 1].
    fn rnd(r: usize, c: usize, seed: u64) -> Mat<f64> {
        let mut rng = crate::linalg::Rng::lcg(seed);
        Mat::from_fn(r, c, |_, _| rng.uniform() * 2.0 - 1.0)
    }

    #[test]
    fn oriented_fit_matches_the_row_solver_without_the_term_and_is_stationary_with_it() {
        let (kn, km, q) = (5, 7, 20);
        let an = rnd(kn, q, 1);
        let am = rnd(km, q, 2);
        let ln: Vec<f64> = (0..kn).map(|i| i as f64 * 1.3).collect();
        let lm: Vec<f64> = (0..km).map(|i| i as f64 * 1.1).collect();
        let opts = EstimateOptions {
            alpha: 0.3,
            weights: Some((0..q).map(|j| 0.5 + (j % 3) as f64).collect()),
        };
        let (c0, _) = estimate(
            an.as_ref(),
            am.as_ref(),
            &ln,
            &lm,
            &opts,
            &CancelToken::never(),
        )
        .unwrap();
        let (c1, _) =
            estimate_oriented(an.as_ref(), am.as_ref(), &ln, &lm, &[], &[], &opts, 0.0).unwrap();
        assert!((&c0 - &c1).norm_l2() < 1e-10 * c0.norm_l2());
        // With the term: the gradient of the objective vanishes at the solution.
        let on: Vec<Mat<f64>> = (0..3).map(|s| rnd(kn, kn, 10 + s)).collect();
        let om: Vec<Mat<f64>> = (0..3).map(|s| rnd(km, km, 20 + s)).collect();
        let wo = 0.7;
        let (c, _) =
            estimate_oriented(an.as_ref(), am.as_ref(), &ln, &lm, &on, &om, &opts, wo).unwrap();
        assert!((&c - &c0).norm_l2() > 1e-3, "the term changed nothing");
        let d2: Vec<f64> = opts
            .weights
            .as_ref()
            .unwrap()
            .iter()
            .map(|x| x * x)
            .collect();
        let g = Mat::from_fn(km, km, |a, b| {
            (0..q).map(|j| am[(a, j)] * d2[j] * am[(b, j)]).sum::<f64>()
        });
        let trace: f64 = (0..km).map(|j| g[(j, j)]).sum();
        let energy: f64 = om.iter().map(|o| o.squared_norm_l2()).sum();
        let w = wo * trace / energy;
        let sc = ln.iter().chain(&lm).fold(0.0f64, |m, &l| m.max(l));
        let res = &c * &am - &an;
        let resd = Mat::from_fn(kn, q, |i, j| res[(i, j)] * d2[j]);
        let mut grad = &resd * am.transpose();
        for i in 0..kn {
            for j in 0..km {
                grad[(i, j)] += opts.alpha * ((lm[j] - ln[i]) / sc).powi(2) * c[(i, j)];
            }
        }
        for (n_, m_) in on.iter().zip(&om) {
            let e = &c * m_ - n_ * &c;
            grad += (&e * m_.transpose() - n_.transpose() * &e) * faer::Scale(w);
        }
        assert!(
            grad.norm_l2() < 1e-9 * c.norm_l2(),
            "gradient {}",
            grad.norm_l2()
        );
    }
}
