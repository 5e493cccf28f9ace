//! Point descriptors (paper §7.2): the functions `F` whose projections `A = Phi^+ F` constrain the
//! functional map (DESIGN.md §1, `C A_M ≈ A_N`).
//!
//! Two tiers: kernels on plain arrays ([`spectral`], [`curvature`], [`saliency`]) and
//! [`compute_descriptors`] on a (mesh, eigenbasis) pair.
//!
//! The paper computes 310 functions "equally distributed" over five families; the defaults of
//! [`DescriptorOptions`] give 62 per family:
//! - **HKS**: 62 log-spaced times from the spectrum ([`spectral::hks_times`]);
//! - **WKS** at three variances (`sigma = {0.035, 0.07, 0.14} x` the log-spectrum range, pyFM's
//!   single value being 0.07): 21 + 21 + 20 energies;
//! - **curvature**: Gaussian K (angle defect / area) and mean H (cotan Laplacian of positions,
//!   signed by the normal), each at 31 heat-diffusion times (`t = 0`, i.e. the projection onto
//!   the basis, then 30 log-spaced times in the HKS range);
//! - **log curvature**: `log(|K_t| + eps)` and `log(|H_t| + eps)` of the same diffused curvatures,
//!   with K and H made scale-free first (`K area / 4 pi`, `H sqrt(area / 4 pi)`, both 1 on a
//!   sphere), so the log of each diffusion level is new (non-linear) information;
//! - **saliency** (Lee et al. 2005, Euclidean neighbourhoods, `eps = 0.3%` of [`diameter`]): the
//!   5 per-scale maps and the combined map, each at 10-11 diffusion times (62 columns).
//!
//! The diffused copies of one base function have coefficients `e^{-lambda t} a`: they re-weight
//! frequencies of the same function rather than adding independent information.
//!
//! **Normalisation**: every column has unit A-norm (`f^T A f = 1`), then each family is scaled
//! by `1 / sqrt(its column count)` so every family has the same total weight (squared Frobenius
//! A-norm 1, less by the columns left zero below) in the fit, whatever its count. A column whose
//! A-norm is at most [`COLUMN_NOISE_REL`] times its family's scale (the largest A-norm among the
//! family's columns, and at least `sqrt(area)`, the A-norm of the constant 1, for the scale-free
//! curvature, log-curvature and saliency families) is rounding noise of an identically-zero
//! function (e.g. H on a plane, an identically-zero saliency level): it is **left zero**, not
//! stretched to unit norm, so it constrains nothing in the fit.
//!
//! **Saliency kernel**: [`saliency::saliency`] by default (`fast_saliency = true`);
//! [`saliency::saliency_reference`] (same values to ~1e-12, about 10x slower) with
//! `fast_saliency = false`.
//!
//! [`compute_descriptors`] polls a cancel flag between families and, inside the saliency
//! kernels, once per vertex.

pub mod curvature;
pub mod saliency;
pub mod spectral;

use crate::cancel::CancelToken;
use crate::mesh::Mesh;
use crate::spectral::Eigenbasis;
use faer::{Mat, MatRef};

/// Relative A-norm under which a descriptor column is left zero (module documentation).
pub const COLUMN_NOISE_REL: f64 = 1e-10;

/// A family of descriptors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Hks,
    Wks,
    Curvature,
    LogCurvature,
    Saliency,
}

/// Options of [`compute_descriptors`]; the default reproduces the paper's 310 functions.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct DescriptorOptions {
    /// Number of HKS columns.
    pub hks: usize,
    /// Number of WKS columns, split as evenly as possible over `wks_sigmas`.
    pub wks: usize,
    /// WKS standard deviations as fractions of `ln lambda_max - ln lambda_1`.
    pub wks_sigmas: Vec<f64>,
    /// Number of curvature columns (K and H, diffused).
    pub curvature: usize,
    /// Number of log-curvature columns.
    pub log_curvature: usize,
    /// Number of saliency columns.
    pub saliency: usize,
    /// `eps` of `log(|K| + eps)`, on the scale-free curvatures.
    pub log_eps: f64,
    /// Lee et al.'s `eps` as a fraction of [`diameter`] (their bounding-box diagonal).
    pub saliency_eps: f64,
    /// Saliency scales in units of `eps`.
    pub saliency_scales: Vec<f64>,
    /// Use only the first `spectral_k` eigenpairs for HKS/WKS and diffusion (all when `None`).
    pub spectral_k: Option<usize>,
    /// Apply the per-column and per-family normalisation.
    pub normalize: bool,
    /// Saliency by the fast kernel [`saliency::saliency`] (default) instead of
    /// [`saliency::saliency_reference`] (same values to ~1e-12, about 10x slower).
    pub fast_saliency: bool,
}

impl Default for DescriptorOptions {
    fn default() -> Self {
        DescriptorOptions {
            hks: 62,
            wks: 62,
            wks_sigmas: vec![0.035, 0.07, 0.14],
            curvature: 62,
            log_curvature: 62,
            saliency: 62,
            log_eps: 1e-2,
            saliency_eps: 0.003,
            saliency_scales: vec![2.0, 3.0, 4.0, 5.0, 6.0],
            spectral_k: None,
            normalize: true,
            fast_saliency: true,
        }
    }
}

impl DescriptorOptions {
    /// Column weights (length `self.count()`) from one weight per family, in the column order
    /// of [`compute_descriptors`] (HKS, WKS, curvature, log curvature, saliency).
    pub fn family_column_weights(&self, w: &[f64]) -> Vec<f64> {
        let counts = [
            self.hks,
            self.wks,
            self.curvature,
            self.log_curvature,
            self.saliency,
        ];
        counts
            .iter()
            .zip(w)
            .flat_map(|(&c, &x)| std::iter::repeat_n(x, c))
            .collect()
    }

    /// Total number of columns.
    pub fn count(&self) -> usize {
        self.hks + self.wks + self.curvature + self.log_curvature + self.saliency
    }
}

/// Columns `start..start + len` of [`Descriptors::values`] belong to `family`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FamilyRange {
    pub family: Family,
    pub start: usize,
    pub len: usize,
}

/// Descriptor values: n x q, families in the order HKS, WKS, curvature, log curvature, saliency.
#[derive(Clone, Debug)]
pub struct Descriptors {
    pub values: Mat<f64>,
    pub families: Vec<FamilyRange>,
}

/// Why descriptors could not be computed.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum DescriptorError {
    #[error("the basis has {basis} vertices but the mesh has {mesh}")]
    BasisMismatch { mesh: usize, basis: usize },
    #[error("the spectrum needs at least two non-zero eigenvalues (basis has k = {k})")]
    SpectrumTooShort { k: usize },
    #[error("descriptor column {column} ({family:?}) has a non-finite value at vertex {vertex}")]
    NonFinite {
        family: Family,
        column: usize,
        vertex: usize,
    },
    #[error(transparent)]
    Canceled(#[from] crate::cancel::Canceled),
}

/// Split `total` into `parts` near-equal counts (the first ones get the remainder).
fn split(total: usize, parts: usize) -> Vec<usize> {
    if parts == 0 {
        return Vec::new();
    }
    (0..parts)
        .map(|i| total / parts + usize::from(i < total % parts))
        .collect()
}

/// Diffuse each column of `base` at its share of `count` times (`0`, then log-spaced in `range`).
fn diffused(
    evals: &[f64],
    evecs: MatRef<'_, f64>,
    mass: &[f64],
    base: &[Vec<f64>],
    count: usize,
    range: (f64, f64),
    post: impl Fn(f64) -> f64,
) -> Mat<f64> {
    let n = evecs.nrows();
    let shares = split(count, base.len());
    let mut out = Mat::zeros(n, count);
    let mut col = 0;
    for (b, &m) in base.iter().zip(&shares) {
        if m == 0 {
            continue;
        }
        let mut times = vec![0.0];
        times.extend(spectral::geomspace(range.0, range.1, m - 1));
        let f = Mat::from_fn(n, 1, |i, _| b[i]);
        let d = spectral::heat_diffuse(evals, evecs, mass, f.as_ref(), &times);
        for c in 0..m {
            for i in 0..n {
                out[(i, col)] = post(d[(i, c)]);
            }
            col += 1;
        }
    }
    out
}

/// `ln x` for normal positive finite x, branch-free so that loops vectorise: `x = 2^e m` with
/// `m` in `[sqrt(1/2), sqrt(2))`, `ln m = 2 atanh(s)`, `s = (m - 1) / (m + 1)`, `|s| < 0.172`,
/// series to `s^23` (remainder < 1e-19). Within 2e-16 absolute + 2e-16 relative of `f64::ln`
/// (tested).
#[inline(always)]
fn ln_normal(x: f64) -> f64 {
    let bits = x.to_bits();
    let mant = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000); // [1, 2)
    // Biased exponent as f64 through the 2^52 trick (no int -> float conversion).
    let ebits = (bits >> 52) & 0x7ff;
    let e = f64::from_bits(0x4330_0000_0000_0000 | ebits) - 4503599627370496.0 - 1023.0;
    let big = mant > std::f64::consts::SQRT_2;
    let m = if big { 0.5 * mant } else { mant };
    let e = if big { e + 1.0 } else { e };
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let mut p = 1.0 / 23.0;
    for k in (0..11).rev() {
        p = p * s2 + 1.0 / (2 * k + 1) as f64;
    }
    e * std::f64::consts::LN_2 + 2.0 * s * p
}

/// `x <- ln(|x| + eps)` over a column; the fast branch-free log when every `|x| + eps` is a
/// normal positive finite number, `f64::ln` otherwise.
fn log_abs_plus_in_place(col: &mut [f64], eps: f64) {
    if col
        .iter()
        .all(|x| (x.abs() + eps).is_normal() && x.abs() + eps > 0.0)
    {
        col.iter_mut().for_each(|x| *x = ln_normal(x.abs() + eps));
    } else {
        col.iter_mut().for_each(|x| *x = (x.abs() + eps).ln());
    }
}

/// Rotation-invariant size used in place of Lee et al.'s bounding-box diagonal:
/// `2 max_i |x_i - centroid|` (the axis-aligned box diagonal changes under rotations).
pub fn diameter(points: &[[f64; 3]]) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let mut c = [0.0; 3];
    for p in points {
        c = crate::mesh::add(c, *p);
    }
    let c = crate::mesh::scale(c, 1.0 / points.len() as f64);
    2.0 * points
        .iter()
        .map(|p| crate::mesh::norm(crate::mesh::sub(*p, c)))
        .fold(0.0, f64::max)
}

/// All descriptor families of `mesh` with its eigenbasis (n x `opts.count()`), polling `cancel`
/// between families and inside the saliency kernel ([`DescriptorError::Canceled`] when it is
/// raised).
pub fn compute_descriptors(
    mesh: &Mesh,
    basis: &Eigenbasis,
    opts: &DescriptorOptions,
    cancel: &CancelToken,
) -> Result<Descriptors, DescriptorError> {
    cancel.check()?;
    let n = mesh.n_vertices();
    if basis.n() != n || basis.evecs.nrows() != n {
        return Err(DescriptorError::BasisMismatch {
            mesh: n,
            basis: basis.n(),
        });
    }
    let k = opts.spectral_k.unwrap_or(basis.k()).min(basis.k());
    let evals = &basis.evals[..k];
    let evecs = basis.evecs.subcols(0, k);
    let (l1, lmax) =
        spectral::spectral_range(evals).ok_or(DescriptorError::SpectrumTooShort { k })?;
    let c = 4.0 * std::f64::consts::LN_10;
    let trange = (c / lmax, c / l1);
    let mass = &basis.mass;

    let mut blocks: Vec<(Family, Mat<f64>)> = Vec::new();
    // HKS and WKS (at every variance) in one GEMM `(Phi ∘ Phi) W^T`.
    let times = spectral::hks_times(evals, opts.hks);
    let mut weights = spectral::hks_weights(evals, &times);
    let n_hks = weights.len();
    let shares = split(opts.wks, opts.wks_sigmas.len());
    for (&sf, &m) in opts.wks_sigmas.iter().zip(&shares) {
        let (e, sigma) = spectral::wks_energies(evals, m, sf);
        weights.extend(spectral::wks_weights(evals, &e, sigma));
    }
    let hw = spectral::squared_evecs_times(evecs, &weights);
    blocks.push((Family::Hks, hw.subcols(0, n_hks).to_owned()));
    blocks.push((
        Family::Wks,
        hw.subcols(n_hks, weights.len() - n_hks).to_owned(),
    ));
    cancel.check()?;
    // Curvatures
    let kg = curvature::gaussian_curvature(&mesh.vertices, &mesh.faces);
    let hm = curvature::mean_curvature(&mesh.vertices, &mesh.faces);
    let area: f64 = mass.iter().sum();
    let kn: Vec<f64> = kg
        .iter()
        .map(|k| k * area / (4.0 * std::f64::consts::PI))
        .collect();
    let hn: Vec<f64> = hm
        .iter()
        .map(|h| h * (area / (4.0 * std::f64::consts::PI)).sqrt())
        .collect();
    let base = [kn, hn];
    let curv = diffused(evals, evecs, mass, &base, opts.curvature, trange, |x| x);
    let eps = opts.log_eps;
    let log_of = |x: f64| (x.abs() + eps).ln();
    // Same counts: the same diffused curvatures (one diffusion for both families).
    let log_curv = if opts.log_curvature == opts.curvature {
        let mut l = curv.clone();
        for j in 0..l.ncols() {
            log_abs_plus_in_place(l.col_as_slice_mut(j), eps);
        }
        l
    } else {
        diffused(
            evals,
            evecs,
            mass,
            &base,
            opts.log_curvature,
            trange,
            log_of,
        )
    };
    blocks.push((Family::Curvature, curv));
    blocks.push((Family::LogCurvature, log_curv));
    cancel.check()?;
    // Saliency
    if opts.saliency > 0 {
        let diag = diameter(&mesh.vertices);
        let sigmas: Vec<f64> = opts
            .saliency_scales
            .iter()
            .map(|s| s * opts.saliency_eps * diag)
            .collect();
        let nb = saliency::vertex_neighbours(n, &mesh.faces);
        // Curvature scale of the flat-level rule: max |H|, at least that of the sphere of the
        // same area (so that H which is itself rounding noise gives flat levels).
        let h_scale = hm
            .iter()
            .fold((4.0 * std::f64::consts::PI / area).sqrt(), |m, x| {
                m.max(x.abs())
            });
        let noise = saliency::NOISE_REL * h_scale;
        let kernel = if opts.fast_saliency {
            saliency::saliency
        } else {
            saliency::saliency_reference
        };
        let s = kernel(&mesh.vertices, &hm, &nb, &sigmas, noise, cancel)?;
        cancel.check()?;
        let mut base = s.levels;
        base.push(s.combined);
        blocks.push((
            Family::Saliency,
            diffused(evals, evecs, mass, &base, opts.saliency, trange, |x| x),
        ));
    } else {
        blocks.push((Family::Saliency, Mat::zeros(n, 0)));
    }

    cancel.check()?;
    let q: usize = blocks.iter().map(|(_, b)| b.ncols()).sum();
    let mut values = Mat::zeros(n, q);
    let mut families = Vec::with_capacity(blocks.len());
    let mut start = 0;
    let a_norm = |col: &[f64]| {
        col.iter()
            .zip(mass)
            .map(|(x, a)| a * x * x)
            .sum::<f64>()
            .sqrt()
    };
    for (family, b) in blocks {
        let len = b.ncols();
        for c in 0..len {
            let col = values.col_as_slice_mut(start + c);
            col.copy_from_slice(b.col_as_slice(c));
            if let Some(vertex) = col.iter().position(|x| !x.is_finite()) {
                return Err(DescriptorError::NonFinite {
                    family,
                    column: start + c,
                    vertex,
                });
            }
        }
        if opts.normalize && len > 0 {
            let norms: Vec<f64> = (0..len)
                .map(|c| a_norm(values.col_as_slice(start + c)))
                .collect();
            let floor = match family {
                Family::Hks | Family::Wks => 0.0,
                Family::Curvature | Family::LogCurvature | Family::Saliency => area.sqrt(),
            };
            let tiny = COLUMN_NOISE_REL * norms.iter().fold(floor, |m, &x| m.max(x));
            for (c, &nrm) in norms.iter().enumerate() {
                let s = if nrm > tiny {
                    1.0 / (nrm * (len as f64).sqrt())
                } else {
                    0.0
                };
                values
                    .col_as_slice_mut(start + c)
                    .iter_mut()
                    .for_each(|x| *x *= s);
            }
        }
        families.push(FamilyRange { family, start, len });
        start += len;
    }
    Ok(Descriptors { values, families })
}

#[cfg(test)]
mod tests;
