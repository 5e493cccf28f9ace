use super::*;
use crate::linalg::Rng;

fn random(n: usize, m: usize, rng: &mut Rng) -> Mat<f64> {
    Mat::from_fn(n, m, |_, _| rng.uniform() - 0.5)
}

/// Owned data of a training pair.
struct Owned {
    a_n: Mat<f64>,
    a_m: Mat<f64>,
    ln: Vec<f64>,
    lm: Vec<f64>,
    c_star: Mat<f64>,
}

impl Owned {
    fn pair(&self) -> TrainingPair<'_> {
        TrainingPair {
            a_source: self.a_n.as_ref(),
            a_target: self.a_m.as_ref(),
            evals_source: &self.ln,
            evals_target: &self.lm,
            c_star: self.c_star.as_ref(),
        }
    }
}

/// k x k pairs whose true map is a diagonal of signs (it commutes with equal spectra): the first
/// `good` descriptor columns are transferred exactly (`A_N = C* A_M`), the other `noise` columns
/// are independent noise on both shapes.
fn planted(n_pairs: usize, k: usize, good: usize, noise: usize, seed: u64) -> Vec<Owned> {
    let mut rng = Rng::new(seed);
    (0..n_pairs)
        .map(|_| {
            let lm: Vec<f64> = (0..k)
                .map(|j| j as f64 * 0.3 + 0.05 * rng.uniform())
                .collect();
            let signs: Vec<f64> = (0..k)
                .map(|_| if rng.uniform() < 0.5 { -1.0 } else { 1.0 })
                .collect();
            let c_star = Mat::from_fn(k, k, |i, j| if i == j { signs[i] } else { 0.0 });
            let a_m = random(k, good + noise, &mut rng);
            let mut a_n = Mat::from_fn(k, good + noise, |i, t| signs[i] * a_m[(i, t)]);
            for t in good..good + noise {
                for i in 0..k {
                    a_n[(i, t)] = 2.0 * (rng.uniform() - 0.5);
                }
            }
            Owned {
                a_n,
                a_m,
                ln: lm.clone(),
                lm,
                c_star,
            }
        })
        .collect()
}

#[test]
fn gradient_matches_central_differences() {
    let mut rng = Rng::new(11);
    let (kn, km, q) = (6, 7, 9);
    let owned: Vec<Owned> = (0..2)
        .map(|_| Owned {
            a_n: random(kn, q, &mut rng),
            a_m: random(km, q, &mut rng),
            ln: (0..kn).map(|i| i as f64 * 0.5).collect(),
            lm: (0..km).map(|i| i as f64 * 0.45 + 0.1).collect(),
            c_star: random(kn, km, &mut rng),
        })
        .collect();
    let pairs: Vec<TrainingPair> = owned.iter().map(Owned::pair).collect();
    let v: Vec<f64> = (0..q).map(|_| 0.5 + rng.uniform()).collect();
    let never = CancelToken::never();
    let (l, g) = loss_and_gradient(&pairs, &v, 0.2, &never).unwrap();
    // the loss is that of fmap::estimate with D = sqrt(v)
    let w: Vec<f64> = v.iter().map(|x| x.sqrt()).collect();
    let fits = fit_pairs(&pairs, Some(&w), 0.2, &never).unwrap();
    let direct: f64 = fmap_errors(&pairs, &fits).iter().map(|e| e * e).sum();
    assert!((l - direct).abs() <= 1e-12 * direct, "{l} vs {direct}");
    for t in 0..q {
        let h = 1e-5 * v[t];
        let mut vp = v.clone();
        let mut vm = v.clone();
        vp[t] += h;
        vm[t] -= h;
        let fd = (loss_and_gradient(&pairs, &vp, 0.2, &never).unwrap().0
            - loss_and_gradient(&pairs, &vm, 0.2, &never).unwrap().0)
            / (2.0 * h);
        assert!(
            (fd - g[t]).abs() <= 1e-6 * g.iter().fold(0.0f64, |m, x| m.max(x.abs())),
            "column {t}: adjoint {} vs finite difference {fd}",
            g[t]
        );
    }
}

#[test]
fn learning_drives_noise_columns_towards_zero() {
    let (k, good, noise) = (8, 12, 6);
    let owned = planted(4, k, good, noise, 5);
    let pairs: Vec<TrainingPair> = owned.iter().map(Owned::pair).collect();
    let never = CancelToken::never();
    let opts = LearnOptions {
        alpha: 1e-2,
        ..Default::default()
    };
    let r = learn_weights(&pairs, &opts, &never).unwrap();
    assert!(
        r.loss < 0.05 * r.loss_uniform,
        "{} vs {}",
        r.loss,
        r.loss_uniform
    );
    let mean_sq = r.weights.iter().map(|w| w * w).sum::<f64>() / r.weights.len() as f64;
    assert!((mean_sq - 1.0).abs() < 1e-9, "scale: mean D^2 = {mean_sq}");
    let noise_max = r.weights[good..].iter().fold(0.0f64, |m, &w| m.max(w));
    let good_min = r.weights[..good]
        .iter()
        .fold(f64::INFINITY, |m, &w| m.min(w));
    assert!(
        noise_max < 0.2 * good_min,
        "noise weights {:?} vs good {:?}",
        &r.weights[good..],
        &r.weights[..good]
    );
    // the learned C is closer to C* on new pairs of the same kind (validation)
    let val = planted(3, k, good, noise, 99);
    let vp: Vec<TrainingPair> = val.iter().map(Owned::pair).collect();
    let e_uniform = fmap_errors(&vp, &fit_pairs(&vp, None, opts.alpha, &never).unwrap());
    let e_learned = fmap_errors(
        &vp,
        &fit_pairs(&vp, Some(&r.weights), opts.alpha, &never).unwrap(),
    );
    for (u, l) in e_uniform.iter().zip(&e_learned) {
        assert!(l < &(0.5 * u), "validation {l} vs uniform {u}");
    }
}

#[test]
fn family_weights_tie_columns_and_learn_the_noise_family_down() {
    let (k, good, noise) = (8, 12, 6);
    let owned = planted(3, k, good, noise, 8);
    let pairs: Vec<TrainingPair> = owned.iter().map(Owned::pair).collect();
    // three families: two good ones and the noise
    let groups: Vec<usize> = (0..good + noise)
        .map(|t| {
            if t < 6 {
                0
            } else if t < good {
                1
            } else {
                2
            }
        })
        .collect();
    let opts = LearnOptions {
        alpha: 1e-2,
        groups: Some(groups.clone()),
        ..Default::default()
    };
    let r = learn_weights(&pairs, &opts, &CancelToken::never()).unwrap();
    for (t, &g) in groups.iter().enumerate() {
        let first = groups.iter().position(|&x| x == g).unwrap();
        assert_eq!(r.weights[t], r.weights[first]);
    }
    assert!(r.weights[good] < 0.2 * r.weights[0].min(r.weights[6]));
    assert!(r.loss < r.loss_uniform);
    let bad = LearnOptions {
        groups: Some(vec![0, 2]),
        ..Default::default()
    };
    assert!(matches!(
        learn_weights(&pairs, &bad, &CancelToken::never()),
        Err(LearnError::InvalidOption(_))
    ));
}

#[test]
fn subspace_recovers_a_planted_well_mapped_subspace() {
    let mut rng = Rng::new(21);
    let (k, p) = (12, 5);
    // P: an orthonormal k x p basis; the fits are exact on span(P), wrong elsewhere
    let mut pm = random(k, p, &mut rng);
    crate::linalg::cholqr_pass(&mut pm).unwrap();
    crate::linalg::cholqr_pass(&mut pm).unwrap();
    let proj = Mat::from_fn(k, k, |i, j| {
        (if i == j { 1.0 } else { 0.0 }) - (0..p).map(|c| pm[(i, c)] * pm[(j, c)]).sum::<f64>()
    });
    let owned: Vec<Owned> = (0..3)
        .map(|_| Owned {
            a_n: random(k, 4, &mut rng),
            a_m: random(k, 4, &mut rng),
            ln: vec![0.0; k],
            lm: vec![0.0; k],
            c_star: random(k, k, &mut rng),
        })
        .collect();
    let pairs: Vec<TrainingPair> = owned.iter().map(Owned::pair).collect();
    let fits: Vec<Mat<f64>> = owned
        .iter()
        .map(|o| &o.c_star + random(k, k, &mut rng) * &proj)
        .collect();
    let (y, evals) = learn_subspace(&pairs, &fits, p).unwrap();
    // span(Y) = span(P): ||P^T Y||_F^2 = p, and the p smallest eigenvalues vanish
    let overlap = pm.transpose() * &y;
    let f2: f64 = (0..p)
        .flat_map(|i| (0..p).map(move |j| (i, j)))
        .map(|(i, j)| overlap[(i, j)].powi(2))
        .sum();
    assert!((f2 - p as f64).abs() < 1e-9, "overlap {f2}");
    assert!(evals.iter().all(|e| e.abs() < 1e-9), "{evals:?}");
    let yty = y.transpose() * &y;
    for i in 0..p {
        for j in 0..p {
            let want = if i == j { 1.0 } else { 0.0 };
            assert!((yty[(i, j)] - want).abs() < 1e-10);
        }
    }
    assert!(matches!(
        learn_subspace(&pairs, &fits, k + 1),
        Err(LearnError::InvalidOption(_))
    ));
}

#[test]
fn mismatched_pairs_are_named() {
    let owned = planted(2, 5, 6, 0, 1);
    let mut pairs: Vec<TrainingPair> = owned.iter().map(Owned::pair).collect();
    let short = Mat::<f64>::zeros(5, 4);
    pairs[1].a_target = short.as_ref();
    assert!(matches!(
        loss_and_gradient(&pairs, &[1.0; 6], 0.1, &CancelToken::never()),
        Err(LearnError::Shape { pair: 1, .. })
    ));
    assert!(matches!(
        learn_weights(&[], &LearnOptions::default(), &CancelToken::never()),
        Err(LearnError::NoPairs)
    ));
}
