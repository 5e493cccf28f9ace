//! Refinement of a continuous map after the flow (issue 13, item 3): every source vertex keeps a
//! surface point on the target and moves locally, so that the map uses all of C's frequencies
//! while staying continuous.
//!
//! Conventions of DESIGN.md §1: `T : N -> M` (source N, target M), `C` is k_N x k_M and takes
//! coefficients on M to coefficients on N; `C_T = Phi_N^T A_N P_T Phi_M`.
//!
//! One pass at size k (spectral point step of ZoomOut, Melzi et al. 2019, done on target
//! *faces* as in Ezuz & Ben-Chen, "Deblurring and Denoising of Maps between Shapes", SGP 2017,
//! with the Dirichlet term of Magnet et al., 3DV 2022):
//! ```text
//! C_k   = C (fixed, given)  or  Phi_N[:, :k]^T A_N P_T Phi_M[:, :k]    (ZoomOut re-estimation)
//! E     = [ Phi_M[:, :k] C_k^T | w X_M ]           target embedding, n_M x (k + 3)
//! Y     = (A_N + tau L_N)^{-1} A_N X_T             smoothed images (X_T = positions of T(p)), n_N x 3
//! Q     = [ Phi_N[:, :k] | w Y ]                   query, n_N x (k + 3)
//! T'(p) = argmin over points x in the target faces near T(p) of | E(x) - Q[p] |^2
//! ```
//! `E(x)` is the barycentric interpolation of E in x's face, so the minimiser is the closest
//! point on an embedded triangle (`project::closest_on_triangle`). The smoothing `Y` is the
//! minimiser of `|Y - X_T|^2_A + tau tr(Y^T L_N Y)` (the Dirichlet energy of the map); pulling
//! each point towards it in the last three coordinates is the Dirichlet regularisation. The
//! coordinate weight is `w^2 = mu * sum_{i<k} lambda_M,i / (2 area_M)`: a displacement h moves the
//! spectral part by about `h^2 sum lambda_i / (2 area)` (since `∫|grad phi_i|^2 = lambda_i`), so
//! `mu = 1` weighs both parts alike. `tau = smoothing * hbar^2` with `hbar` the mean source edge.
//! The default is `mu = 0` (plain spectral projection): from the point-map starts the smoothed
//! images pull points off their NN positions (FAUST-5k: own mean error 0.0148 at mu = 0, 0.0151
//! at 0.3, 0.0159 at 1; TOSCA-5k and SCAPE equal within 1-2%; `docs/results/refine_dirichlet.md`).
//!
//! Untangling after the passes: the barrier untangler of `crate::flow::untangle` (per source
//! one-ring, the image of the centre moves on the target towards the position maximising the
//! smallest signed area ratio of its faces; a move is kept only if it does not add a flipped or
//! collapsed face; a crumpled region may fall back to the refinement's input map there), for at
//! most `untangle` passes per round. The flip test is the one of
//! `metrics::quality::orientation`. A hard barrier *during* the passes (undo the moves that flip
//! a face) was tried and rejected: undoing one corner while its neighbours moved flips the next
//! face, and on SCAPE it cascaded to a third of the vertices and froze the map. After the last
//! pass no point moves any more, so the untangler's local moves cannot cascade.
//!
//! Polish (`polish`, default 0): after the untangling, passes whose proposals (the pass above at
//! the final size) a point takes only where its source one-ring gets no more flipped or
//! collapsed faces (`flow::untangle::move_without_new_flips`). The proposals do not depend on
//! the neighbours' points, so the passes only undo the untangler's detours where that is free.
//!
//! Start (`start`, chosen by the pipeline, `pipeline::stages::refine`): the flowed map (it is
//! continuous but keeps the flow's residual error where T0 was far off, and the local search
//! moves a point at most `rings` rings per pass), the nearest-neighbour map of the chosen C
//! (globally right where ZoomOut is, but noisy: the passes smooth it and the untangler unfolds
//! it), or all of them, keeping the result of least spectral energy under the chosen C.
//!
//! Schedule: ZoomOut sizes `k0, k0 + step, ..., k_final`, then `final_iterations` more passes at
//! `k_final`; with a fixed C, `final_iterations` passes at C's size.

pub mod project;

use crate::cancel::{CancelToken, Canceled};
use crate::flow::untangle::UntangleOptions;
use crate::linalg::{SparseLlt, combine};
use crate::mesh::{Mesh, MeshGeometry, SurfacePoint, norm, sub};
use crate::spectral::{Eigenbasis, cotangent_stiffness};
use faer::{Accum, Mat, MatRef, Par};
use project::{LocalSearch, Scratch};
use rayon::prelude::*;

/// Options of [`refine`] (job option `refine`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineOptions {
    /// Run the refinement after the flow.
    pub enabled: bool,
    /// The pipeline skips the refinement when its basis size k is below this: with few basis
    /// functions the spectral embedding cannot place points more finely than the flow (an exact
    /// T0 on the service test's small pair at k = 20 came out at mean error 0.025).
    pub min_k: usize,
    /// Use the job's functional map C as given (fixed) instead of re-estimating C from the map
    /// at every pass (ZoomOut). Only sensible when C is trusted (e.g. a ground-truth C).
    pub fixed_c: bool,
    /// First ZoomOut size.
    pub k0: usize,
    /// ZoomOut growth per pass (>= 1).
    pub step: usize,
    /// Final size; `None` = the basis size k.
    pub k_final: Option<usize>,
    /// Passes at the final size after the schedule.
    pub final_iterations: usize,
    /// Search radius in target vertex rings around each point's current face.
    pub rings: usize,
    /// mu: weight of the Dirichlet (smoothed-image) coordinates; 0 = plain spectral projection.
    pub dirichlet: f64,
    /// tau in squared mean source edge lengths.
    pub smoothing: f64,
    /// beta of the point step's objective `(1 - beta) |Q[p] - E(x)|^2 + beta sum_i b_i
    /// |Q[p] - E_i|^2` over the corners i of x's face (`project::corner_weighted_on_triangle`);
    /// 0 = closest point on the embedded triangle, towards 1 = nearest vertex. In [0, 1).
    pub corner_weight: f64,
    /// Maximum number of untangling passes (module doc, `flow::untangle`); 0 = none.
    pub untangle: usize,
    /// The map the refinement starts from (the pipeline's choice; [`RefineStart`]).
    pub start: RefineStart,
    /// Barrier-constrained passes after the untangling: every point's best target point under
    /// C_k (k = the final size, C re-estimated unless fixed) is taken only where it flips no
    /// more faces of its source one-ring (`flow::untangle::move_without_new_flips`); stops early
    /// when no point moves. 0 = none.
    pub polish: usize,
    /// First ZoomOut size of a run that starts from a point map (`start` = `nn` or `best`);
    /// `None` = the final size: such a map is ZoomOut's result at full size, and the passes
    /// re-estimate C from it and project it on the target's faces (this moves it: it is not
    /// an exact fixed point; `point_map_k0` 80 or 30 did not do better on FAUST 088 -> 089).
    pub point_map_k0: Option<usize>,
}

/// Which map the pipeline's refinement starts from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RefineStart {
    /// The flowed map (continuous, as far from the truth as the flow left it).
    Flow,
    /// The point map of the chosen functional map (ZoomOut's nearest neighbours: accurate but
    /// not continuous; the passes and the untangler make it so).
    Nn,
    /// Both, keeping the result of smaller spectral energy under the chosen C.
    Best,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            enabled: true,
            min_k: 100,
            fixed_c: false,
            k0: 20,
            step: 5,
            k_final: None,
            final_iterations: 2,
            rings: 2,
            dirichlet: 0.0,
            smoothing: 1.0,
            corner_weight: 0.0,
            untangle: 10,
            start: RefineStart::Best,
            point_map_k0: None,
            polish: 0,
        }
    }
}

/// Why the refinement failed.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum RefineError {
    #[error("invalid option: {0}")]
    InvalidOption(String),
    #[error("shape mismatch: {0}")]
    Shape(String),
    #[error("Dirichlet smoothing: {0}")]
    Factor(String),
    #[error(transparent)]
    Canceled(#[from] Canceled),
}

/// One pass of [`refine`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PassStats {
    /// Spectral size k of this pass.
    pub k: usize,
    /// Area-weighted mean of `|E(T'(p)) - Q[p]|^2` over the source, spectral part only
    /// (the ZoomOut alignment energy of the new map under this pass' C_k).
    pub energy: f64,
    /// Source vertices whose point changed.
    pub moved: usize,
    /// Flipped source faces after the pass.
    pub flipped: usize,
}

/// One pass' proposals: every source vertex's best target point under C_k (module doc), with
/// C_k and the target embedding (row-major n_M x d) they were found in.
struct PassProposal {
    proposals: Vec<SurfacePoint>,
    c: Mat<f64>,
    emb: Vec<f64>,
    d: usize,
}

/// Result of [`refine`].
#[derive(Clone, Debug)]
pub struct RefineResult {
    pub points: Vec<SurfacePoint>,
    /// C_k of the last pass (k x k).
    pub c: Mat<f64>,
    /// Flipped source faces of the input map.
    pub flipped_initial: usize,
    pub passes: Vec<PassStats>,
    /// Untangling passes run.
    pub untangle_rounds: usize,
    /// The barrier-constrained passes after the untangling (`polish`; `moved` = points moved).
    pub polish: Vec<PassStats>,
    /// Flipped source faces of the result.
    pub flipped_final: usize,
}

/// What the refinement runs of one job share (the pipeline runs up to one per start): both
/// meshes' geometry (the job's [`MeshGeometry`]: target adjacency, vertex faces, normals and
/// area; both topologies and frames for the untangler), both bases, and the Dirichlet smoother
/// `(A_N + tau L_N) = LL^T` (module doc), factorised once.
pub struct RefineSetup<'a> {
    source: &'a MeshGeometry<'a>,
    target: &'a MeshGeometry<'a>,
    basis_n: &'a Eigenbasis,
    basis_m: &'a Eigenbasis,
    /// `(opts.smoothing, factor)` when `opts.dirichlet > 0`.
    smoother: Option<(f64, SparseLlt)>,
}

impl<'a> RefineSetup<'a> {
    /// Checks that the bases fit the meshes and factorises the smoother for `opts` (only
    /// `dirichlet > 0` and `smoothing` matter here; [`Self::refine`] refuses options that need
    /// another smoother).
    pub fn new(
        source: &'a MeshGeometry<'a>,
        target: &'a MeshGeometry<'a>,
        basis_n: &'a Eigenbasis,
        basis_m: &'a Eigenbasis,
        opts: &RefineOptions,
    ) -> Result<Self, RefineError> {
        let (nn, nm) = (source.mesh().n_vertices(), target.mesh().n_vertices());
        if basis_n.n() != nn || basis_m.n() != nm {
            return Err(RefineError::Shape(format!(
                "source {nn} vertices (basis {}), target {nm} (basis {})",
                basis_n.n(),
                basis_m.n()
            )));
        }
        let smoother = if opts.dirichlet > 0.0 {
            let h = mean_edge(source.mesh());
            let l = cotangent_stiffness(source.mesh());
            let k = combine(&l, opts.smoothing * h * h, &basis_n.mass, 1.0)
                .map_err(|e| RefineError::Factor(e.to_string()))?;
            let llt = SparseLlt::new(&k).map_err(|e| RefineError::Factor(e.to_string()))?;
            Some((opts.smoothing, llt))
        } else {
            None
        };
        Ok(RefineSetup {
            source,
            target,
            basis_n,
            basis_m,
            smoother,
        })
    }

    /// Refine `init` (one target surface point per source vertex). `fixed_c` (k_N x k_M, at
    /// least the final size square) is used when `opts.fixed_c`. `fallback` is the map a
    /// crumpled region may fall back to in the untangling
    /// (`flow::untangle::untangle_with_reference`; `None` = `init`). `cancel` is polled between
    /// passes. `opts` must ask for the smoother the setup was built with.
    pub fn refine(
        &self,
        init: &[SurfacePoint],
        fixed_c: Option<MatRef<'_, f64>>,
        fallback: Option<&[SurfacePoint]>,
        opts: &RefineOptions,
        cancel: &CancelToken,
    ) -> Result<RefineResult, RefineError> {
        let smoother = match (&self.smoother, opts.dirichlet > 0.0) {
            (Some((tau, llt)), true) if *tau == opts.smoothing => Some(llt),
            (None, false) => None,
            _ => {
                return Err(RefineError::InvalidOption(
                    "refine.dirichlet / refine.smoothing differ from the setup's".into(),
                ));
            }
        };
        refine_run(self, smoother, init, fixed_c, fallback, opts, cancel)
    }
}

/// [`RefineSetup::refine`] with the setup's smoother.
fn refine_run(
    setup: &RefineSetup<'_>,
    smoother: Option<&SparseLlt>,
    init: &[SurfacePoint],
    fixed_c: Option<MatRef<'_, f64>>,
    fallback: Option<&[SurfacePoint]>,
    opts: &RefineOptions,
    cancel: &CancelToken,
) -> Result<RefineResult, RefineError> {
    let (source, target) = (setup.source.mesh(), setup.target.mesh());
    let (basis_n, basis_m) = (setup.basis_n, setup.basis_m);
    let (nn, nm) = (source.n_vertices(), target.n_vertices());
    if init.len() != nn {
        return Err(RefineError::Shape(format!(
            "map has {} points, source {nn} vertices",
            init.len(),
        )));
    }
    if !(0.0..1.0).contains(&opts.corner_weight) {
        return Err(RefineError::InvalidOption(format!(
            "refine.corner_weight = {} is outside [0, 1)",
            opts.corner_weight
        )));
    }
    if opts.step == 0 {
        return Err(RefineError::InvalidOption(
            "refine.step must be >= 1".into(),
        ));
    }
    let kmax = basis_n.k().min(basis_m.k());
    let kf = opts.k_final.unwrap_or(kmax);
    if kf == 0 || kf > kmax {
        return Err(RefineError::InvalidOption(format!(
            "refine.k_final = {kf} is outside 1..={kmax}"
        )));
    }
    let schedule: Vec<usize> = if opts.fixed_c {
        let c = fixed_c.ok_or_else(|| {
            RefineError::InvalidOption("refine.fixed_c needs a functional map".into())
        })?;
        let k = kf.min(c.nrows()).min(c.ncols());
        vec![k; opts.final_iterations.max(1)]
    } else {
        let mut s = Vec::new();
        let mut k = opts.k0.clamp(1, kf);
        loop {
            s.push(k);
            if k == kf {
                break;
            }
            k = (k + opts.step).min(kf);
        }
        s.extend(std::iter::repeat_n(kf, opts.final_iterations));
        s
    };
    if init.iter().any(|p| p.face as usize >= target.n_faces()) {
        return Err(RefineError::Shape("a point's face is out of range".into()));
    }

    let adjacency = setup.target.vertex_adjacency();
    let vertex_faces = &setup.target.topology().vertex_faces;
    let target_normals = setup.target.face_normals();
    let target_area = setup.target.area();
    let mut points = init.to_vec();
    let flips = |pts: &[SurfacePoint]| flipped_faces(source, target, target_normals, pts);
    let flipped_initial = flips(&points).iter().filter(|&&f| f).count();
    let mut passes = Vec::with_capacity(schedule.len());
    let mut c_last = Mat::zeros(0, 0);
    let pass = |points: &[SurfacePoint], k: usize| -> Result<PassProposal, RefineError> {
        let c = match (opts.fixed_c, fixed_c) {
            (true, Some(c)) => c.submatrix(0, 0, k, k).to_owned(),
            _ => crate::fmap::convert::surface_map_to_fmap_kernel(
                points,
                &target.faces,
                basis_n.evecs.subcols(0, k),
                &basis_n.mass,
                basis_m.evecs.subcols(0, k),
            )
            .map_err(|e| RefineError::Shape(e.to_string()))?,
        };
        let w = if smoother.is_some() {
            let s: f64 = basis_m.evals[..k].iter().sum();
            (opts.dirichlet * s / (2.0 * target_area)).sqrt()
        } else {
            0.0
        };
        let d = if smoother.is_some() { k + 3 } else { k };
        // target embedding E, row-major n_M x d
        let mut e = Mat::<f64>::zeros(nm, k);
        faer::linalg::matmul::matmul(
            e.as_mut(),
            Accum::Replace,
            basis_m.evecs.subcols(0, k),
            c.transpose(),
            1.0,
            Par::Seq,
        );
        let mut emb = vec![0.0; nm * d];
        emb.par_chunks_mut(d).enumerate().for_each(|(q, row)| {
            for j in 0..k {
                row[j] = e[(q, j)];
            }
            if d > k {
                for j in 0..3 {
                    row[k + j] = w * target.vertices[q][j];
                }
            }
        });
        drop(e);
        // smoothed images Y (n_N x 3)
        let y = smoother.map(|llt| {
            let mut rhs = Mat::from_fn(nn, 3, |p, j| {
                basis_n.mass[p] * points[p].position(target)[j]
            });
            llt.solve_in_place(rhs.as_mut());
            rhs
        });
        let search = LocalSearch {
            emb: &emb,
            d,
            faces: &target.faces,
            adjacency,
            vertex_faces,
            corner_weight: opts.corner_weight,
        };
        let proposals: Vec<SurfacePoint> = (0..nn)
            .into_par_iter()
            .map_init(
                || (Scratch::new(nm), vec![0.0; d]),
                |(scratch, x), p| {
                    for (j, xj) in x.iter_mut().take(k).enumerate() {
                        *xj = basis_n.evecs[(p, j)];
                    }
                    if let Some(y) = &y {
                        for j in 0..3 {
                            x[k + j] = w * y[(p, j)];
                        }
                    }
                    let (face, bary, _) = search.best_point(x, points[p].face, opts.rings, scratch);
                    SurfacePoint { face, bary }
                },
            )
            .collect();
        Ok(PassProposal {
            proposals,
            c,
            emb,
            d,
        })
    };
    // a pass' figures once its `moved` points are in `pts`
    let stats = |pts: &[SurfacePoint], emb: &[f64], d: usize, k: usize, moved: usize| PassStats {
        k,
        energy: spectral_energy(pts, emb, d, k, basis_n, &target.faces),
        moved,
        flipped: flips(pts).iter().filter(|&&f| f).count(),
    };
    for &k in &schedule {
        cancel.check()?;
        let PassProposal {
            proposals,
            c,
            emb,
            d,
        } = pass(&points, k)?;
        let moved = proposals
            .iter()
            .zip(&points)
            .filter(|(a, b)| a != b)
            .count();
        points = proposals;
        passes.push(stats(&points, &emb, d, k, moved));
        c_last = c;
    }
    cancel.check()?;
    let info = crate::flow::untangle::untangle_with_reference(
        setup.source,
        setup.target,
        &mut points,
        Some(fallback.unwrap_or(init)),
        &UntangleOptions {
            passes: opts.untangle,
            light_fills: true,
            ..Default::default()
        },
    );
    let untangle_rounds = info.passes;
    let k = *schedule.last().unwrap_or(&kf);
    let mut polish = Vec::with_capacity(opts.polish);
    for _ in 0..opts.polish {
        cancel.check()?;
        let PassProposal {
            proposals,
            c,
            emb,
            d,
        } = pass(&points, k)?;
        let moved = crate::flow::untangle::move_without_new_flips(
            setup.source,
            setup.target,
            &mut points,
            &proposals,
        );
        polish.push(stats(&points, &emb, d, k, moved));
        c_last = c;
        if moved == 0 {
            break;
        }
    }
    let flipped_final = polish.last().map_or(info.flipped_after, |p| p.flipped);
    Ok(RefineResult {
        points,
        c: c_last,
        flipped_initial,
        passes,
        untangle_rounds,
        polish,
        flipped_final,
    })
}

/// Per source face: its image under `pts` is flipped (`metrics::quality::orientation`).
pub fn flipped_faces(
    source: &Mesh,
    target: &Mesh,
    target_normals: &[[f64; 3]],
    pts: &[SurfacePoint],
) -> Vec<bool> {
    let pos: Vec<[f64; 3]> = pts.iter().map(|p| p.position(target)).collect();
    crate::metrics::quality::flipped_faces(source, target_normals, pts, &pos)
}

/// Area-weighted mean over source vertices of the spectral residual `|E(T(p)) - Phi_N[p, :k]|^2`.
fn spectral_energy(
    points: &[SurfacePoint],
    emb: &[f64],
    d: usize,
    k: usize,
    basis_n: &Eigenbasis,
    faces: &[[u32; 3]],
) -> f64 {
    let total: f64 = basis_n.mass.iter().sum();
    points
        .par_iter()
        .enumerate()
        .map(|(p, sp)| {
            let f = faces[sp.face as usize];
            let r: f64 = (0..k)
                .map(|j| {
                    let ex: f64 = (0..3)
                        .map(|c| sp.bary[c] * emb[f[c] as usize * d + j])
                        .sum();
                    let t = ex - basis_n.evecs[(p, j)];
                    t * t
                })
                .sum();
            basis_n.mass[p] * r
        })
        .sum::<f64>()
        / total
}

/// Mean edge length over the faces' edges (each interior edge counted twice).
fn mean_edge(m: &Mesh) -> f64 {
    let mut s = 0.0;
    for f in &m.faces {
        for c in 0..3 {
            s += norm(sub(
                m.vertices[f[c] as usize],
                m.vertices[f[(c + 1) % 3] as usize],
            ));
        }
    }
    s / (3 * m.faces.len()).max(1) as f64
}

#[cfg(test)]
mod tests;
