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
mod tests {
    use super::*;
    use crate::fmap::tests::{basis, bent_capsule, k_at_gap};
    use crate::mesh::generate;

    /// Relative A-norm difference of two descriptor columns.
    fn rel_diff(a: &Mat<f64>, b: &Mat<f64>, mass: &[f64], c: usize) -> f64 {
        let (mut d, mut s) = (0.0, 0.0);
        for i in 0..a.nrows() {
            d += mass[i] * (a[(i, c)] - b[(i, c)]).powi(2);
            s += mass[i] * a[(i, c)].powi(2);
        }
        if s > 0.0 { (d / s).sqrt() } else { d.sqrt() }
    }

    #[test]
    fn fast_log_matches_libm() {
        let mut worst = 0.0f64;
        for i in 0..200_000 {
            // 1e-12 .. 1e12, plus values near 1 and near powers of two.
            let x = 10f64.powf(-12.0 + 24.0 * i as f64 / 200_000.0);
            for y in [
                x,
                1.0 + (x - 1.0) * 1e-6,
                2f64.powi(i % 60 - 30) * (1.0 + 1e-9 * i as f64),
            ] {
                let (a, b) = (ln_normal(y), y.ln());
                worst = worst.max((a - b).abs() / (1.0 + b.abs()));
            }
        }
        assert!(worst < 4e-16, "worst error {worst}");
        let mut col = vec![-3.0, 0.0, 1e-300, 2.5];
        log_abs_plus_in_place(&mut col, 1e-2);
        for (x, want) in col
            .iter()
            .zip([3.01f64.ln(), 0.01f64.ln(), 0.01f64.ln(), 2.51f64.ln()])
        {
            assert!((x - want).abs() < 1e-15);
        }
        let mut zero = vec![0.0];
        log_abs_plus_in_place(&mut zero, 0.0);
        assert_eq!(zero[0], f64::NEG_INFINITY);
    }

    #[test]
    fn default_counts_and_family_normalisation() {
        let m = bent_capsule();
        let b = basis(&m, 30);
        let d = compute_descriptors(&m, &b, &DescriptorOptions::default(), &CancelToken::never())
            .unwrap();
        assert_eq!(d.values.ncols(), 310);
        assert_eq!(d.families.len(), 5);
        for f in &d.families {
            assert_eq!(f.len, 62);
            let mut fro = 0.0f64;
            for c in f.start..f.start + f.len {
                for i in 0..m.n_vertices() {
                    fro += b.mass[i] * d.values[(i, c)].powi(2);
                }
            }
            // (no column of this mesh is left zero by the noise rule)
            assert!((fro - 1.0).abs() < 1e-9, "{:?}: {fro}", f.family);
        }
        // Counts are options.
        let o = DescriptorOptions {
            hks: 5,
            wks: 7,
            curvature: 3,
            log_curvature: 0,
            saliency: 4,
            ..Default::default()
        };
        let d = compute_descriptors(&m, &b, &o, &CancelToken::never()).unwrap();
        assert_eq!(d.values.ncols(), 19);
    }

    #[test]
    fn noise_only_columns_are_left_zero_not_stretched() {
        // A tilted plane: H (and so every saliency level) is rounding noise of 0, K is not
        // (the corners carry an angle defect of pi / 2).
        let m = generate::rectangle(1.0, 0.7, 10, 7).transformed(
            generate::rotation([1.0, 0.3, -0.2], 0.9),
            1.0,
            [0.2, 0.1, -0.3],
        );
        let hm = curvature::mean_curvature(&m.vertices, &m.faces);
        let h_max = hm.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        assert!(
            h_max > 0.0 && h_max < 1e-10,
            "H should be rounding noise, max |H| = {h_max}"
        );
        let b = basis(&m, 20);
        let d = compute_descriptors(&m, &b, &DescriptorOptions::default(), &CancelToken::never())
            .unwrap();
        let norm = |c: usize| {
            (0..m.n_vertices())
                .map(|i| b.mass[i] * d.values[(i, c)].powi(2))
                .sum::<f64>()
                .sqrt()
        };
        assert!(
            (0..d.values.ncols())
                .all(|c| (0..m.n_vertices()).all(|i| d.values[(i, c)].is_finite()))
        );
        let unit = 1.0 / 62f64.sqrt();
        let fam = |f: Family| d.families.iter().find(|r| r.family == f).unwrap().clone();
        // Curvature family: 31 K columns (kept, unit norm / sqrt(62)), 31 H columns (zero).
        let curv = fam(Family::Curvature);
        for c in curv.start..curv.start + 31 {
            assert!((norm(c) - unit).abs() < 1e-12, "K column {c}: {}", norm(c));
        }
        for c in curv.start + 31..curv.start + curv.len {
            assert!(
                d.values.col(c).iter().all(|&x| x == 0.0),
                "H column {c} is not zero"
            );
        }
        // Log curvature of the H noise is the constant ln(eps): a genuine column, kept.
        let logc = fam(Family::LogCurvature);
        for c in logc.start..logc.start + logc.len {
            assert!((norm(c) - unit).abs() < 1e-12, "log column {c}");
        }
        // Every saliency level is flat: the whole family is zero.
        let sal = fam(Family::Saliency);
        for c in sal.start..sal.start + sal.len {
            assert!(
                d.values.col(c).iter().all(|&x| x == 0.0),
                "saliency column {c}"
            );
        }
    }

    #[test]
    fn descriptors_are_invariant_to_rigid_motions() {
        let m = bent_capsule();
        let moved = m.transformed(
            generate::rotation([1.0, 2.0, -0.5], 1.1),
            1.0,
            [3.0, -1.0, 0.5],
        );
        let b0 = basis(&m, 41);
        let k = k_at_gap(&b0.evals, 40);
        let b0 = b0.truncated(k);
        let b1 = basis(&moved, k);
        let o = DescriptorOptions::default();
        let d0 = compute_descriptors(&m, &b0, &o, &CancelToken::never()).unwrap();
        let d1 = compute_descriptors(&moved, &b1, &o, &CancelToken::never()).unwrap();
        for c in 0..d0.values.ncols() {
            let r = rel_diff(&d0.values, &d1.values, &b0.mass, c);
            assert!(r < 1e-6, "column {c}: relative difference {r}");
        }
    }

    #[test]
    fn hks_and_wks_are_nearly_invariant_under_isometric_bending() {
        let straight = generate::capsule(0.3, 1.0, 16, 16, 5);
        let bent = bent_capsule();
        let k = 40;
        let b0 = basis(&straight, k);
        let b1 = basis(&bent, k);
        // Same times / energies on both (from the straight spectrum).
        let times = spectral::hks_times(&b0.evals, 10);
        let h0 = spectral::hks(&b0.evals, b0.evecs.as_ref(), &times);
        let h1 = spectral::hks(&b1.evals, b1.evecs.as_ref(), &times);
        let (e, s) = spectral::wks_energies(&b0.evals, 10, 0.07);
        let w0 = spectral::wks(&b0.evals, b0.evecs.as_ref(), &e, s);
        let w1 = spectral::wks(&b1.evals, b1.evecs.as_ref(), &e, s);
        // The bending strains the surface by up to r / R = 10%; HKS moves by ~2%, the narrow-band
        // WKS (sensitive to eigenvalue shifts) by ~10%.
        let hks_worst = (0..10)
            .map(|c| rel_diff(&h0, &h1, &b0.mass, c))
            .fold(0.0, f64::max);
        let wks_worst = (0..10)
            .map(|c| rel_diff(&w0, &w1, &b0.mass, c))
            .fold(0.0, f64::max);
        assert!(hks_worst < 0.03, "HKS changes under bending by {hks_worst}");
        assert!(wks_worst < 0.15, "WKS changes under bending by {wks_worst}");
    }
}
