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
    let d =
        compute_descriptors(&m, &b, &DescriptorOptions::default(), &CancelToken::never()).unwrap();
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
    let d =
        compute_descriptors(&m, &b, &DescriptorOptions::default(), &CancelToken::never()).unwrap();
    let norm = |c: usize| {
        (0..m.n_vertices())
            .map(|i| b.mass[i] * d.values[(i, c)].powi(2))
            .sum::<f64>()
            .sqrt()
    };
    assert!(
        (0..d.values.ncols()).all(|c| (0..m.n_vertices()).all(|i| d.values[(i, c)].is_finite()))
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
