//! A small L-BFGS minimiser (Nocedal & Wright, Alg. 7.4 two-loop recursion) with a weak-Wolfe
//! bisection/expansion line search (Lewis & Overton 2013). One closure returns value and gradient
//! together (they share the exponential).

/// Options of [`minimize`].
#[derive(Clone, Debug)]
pub struct LbfgsOptions {
    /// Iteration cap (accepted steps).
    pub max_iters: usize,
    /// History size m.
    pub memory: usize,
    /// Stop when `||g||_inf <= gtol * max(1, |f|)`.
    pub gtol: f64,
    /// Stop when `f_prev - f <= ftol * max(1, |f|)`.
    pub ftol: f64,
    /// Maximum evaluations per line search.
    pub max_linesearch: usize,
}

impl Default for LbfgsOptions {
    fn default() -> Self {
        LbfgsOptions {
            max_iters: 200,
            memory: 10,
            gtol: 1e-6,
            ftol: 1e-10,
            max_linesearch: 30,
        }
    }
}

/// Why the minimiser stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    GradientTolerance,
    FunctionTolerance,
    MaxIterations,
    LineSearchFailed,
    Canceled,
}

/// Result of [`minimize`].
#[derive(Clone, Debug)]
pub struct LbfgsResult {
    pub x: Vec<f64>,
    pub f: f64,
    pub initial_f: f64,
    pub iterations: usize,
    pub evaluations: usize,
    /// Objective after each accepted iterate, starting with the initial value.
    pub trace: Vec<f64>,
    pub stop: StopReason,
}

fn dotv(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Minimise `fg` from `x0`. `fg(x)` returns `(f(x), grad f(x))`. `canceled()` is polled once per
/// iteration.
pub fn minimize<E>(
    mut fg: impl FnMut(&[f64]) -> Result<(f64, Vec<f64>), E>,
    x0: &[f64],
    opts: &LbfgsOptions,
    canceled: &dyn Fn() -> bool,
) -> Result<LbfgsResult, E> {
    let n = x0.len();
    let mut x = x0.to_vec();
    let (mut f, mut g) = fg(&x)?;
    let mut evals = 1;
    let initial_f = f;
    let mut trace = vec![f];
    let mut hist_s: Vec<Vec<f64>> = Vec::new();
    let mut hist_y: Vec<Vec<f64>> = Vec::new();
    let mut iters = 0;
    let ginf = |g: &[f64]| g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let stop = loop {
        if ginf(&g) <= opts.gtol * f.abs().max(1.0) {
            break StopReason::GradientTolerance;
        }
        if iters >= opts.max_iters {
            break StopReason::MaxIterations;
        }
        if canceled() {
            break StopReason::Canceled;
        }
        // two-loop recursion: d = -H g
        let mut q = g.clone();
        let mut alpha = vec![0.0; hist_s.len()];
        for i in (0..hist_s.len()).rev() {
            let rho = 1.0 / dotv(&hist_y[i], &hist_s[i]);
            alpha[i] = rho * dotv(&hist_s[i], &q);
            for (qj, yj) in q.iter_mut().zip(&hist_y[i]) {
                *qj -= alpha[i] * yj;
            }
        }
        let gamma = match (hist_s.last(), hist_y.last()) {
            (Some(s), Some(y)) => dotv(s, y) / dotv(y, y),
            _ => 1.0 / ginf(&g).max(1e-300).max(dotv(&g, &g).sqrt()),
        };
        for qj in q.iter_mut() {
            *qj *= gamma;
        }
        for i in 0..hist_s.len() {
            let rho = 1.0 / dotv(&hist_y[i], &hist_s[i]);
            let beta = rho * dotv(&hist_y[i], &q);
            for (qj, sj) in q.iter_mut().zip(&hist_s[i]) {
                *qj += (alpha[i] - beta) * sj;
            }
        }
        let mut d: Vec<f64> = q.iter().map(|v| -v).collect();
        let mut gd = dotv(&g, &d);
        if gd >= 0.0 {
            // not a descent direction (should not happen): restart with steepest descent
            hist_s.clear();
            hist_y.clear();
            d = g.iter().map(|v| -v).collect();
            gd = dotv(&g, &d);
        }
        // weak Wolfe line search
        let (c1, c2) = (1e-4, 0.9);
        let (mut lo, mut hi) = (0.0f64, f64::INFINITY);
        let mut t = 1.0;
        let mut accepted = None;
        for _ in 0..opts.max_linesearch {
            let xt: Vec<f64> = x.iter().zip(&d).map(|(a, b)| a + t * b).collect();
            let (ft, gt) = fg(&xt)?;
            evals += 1;
            if !ft.is_finite() || ft > f + c1 * t * gd {
                hi = t;
            } else if dotv(&gt, &d) < c2 * gd {
                lo = t;
            } else {
                accepted = Some((xt, ft, gt));
                break;
            }
            t = if hi.is_finite() {
                0.5 * (lo + hi)
            } else {
                2.0 * lo
            };
        }
        let Some((xn, fnew, gn)) = accepted else {
            break StopReason::LineSearchFailed;
        };
        let s: Vec<f64> = xn.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = gn.iter().zip(&g).map(|(a, b)| a - b).collect();
        let fprev = f;
        x = xn;
        f = fnew;
        g = gn;
        iters += 1;
        trace.push(f);
        if dotv(&s, &y) > 1e-12 * dotv(&y, &y).sqrt() * dotv(&s, &s).sqrt() {
            hist_s.push(s);
            hist_y.push(y);
            if hist_s.len() > opts.memory {
                hist_s.remove(0);
                hist_y.remove(0);
            }
        }
        if fprev - f <= opts.ftol * f.abs().max(1.0) {
            break StopReason::FunctionTolerance;
        }
    };
    let _ = n;
    Ok(LbfgsResult {
        x,
        f,
        initial_f,
        iterations: iters,
        evaluations: evals,
        trace,
        stop,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimises_rosenbrock() {
        let fg = |x: &[f64]| -> Result<(f64, Vec<f64>), ()> {
            let (a, b) = (x[0], x[1]);
            let f = (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2);
            let g = vec![
                -2.0 * (1.0 - a) - 400.0 * a * (b - a * a),
                200.0 * (b - a * a),
            ];
            Ok((f, g))
        };
        let opts = LbfgsOptions {
            gtol: 1e-9,
            ftol: 0.0,
            ..Default::default()
        };
        let r = minimize(fg, &[-1.2, 1.0], &opts, &|| false).unwrap();
        assert!(
            (r.x[0] - 1.0).abs() < 1e-6 && (r.x[1] - 1.0).abs() < 1e-6,
            "{:?}",
            r
        );
        assert!(r.trace.windows(2).all(|w| w[1] <= w[0]));
        assert_eq!(r.trace.len(), r.iterations + 1);
    }

    #[test]
    fn respects_iteration_cap_and_cancel() {
        let fg = |x: &[f64]| -> Result<(f64, Vec<f64>), ()> {
            Ok((
                x.iter().map(|v| v.powi(4)).sum(),
                x.iter().map(|v| 4.0 * v.powi(3)).collect(),
            ))
        };
        let opts = LbfgsOptions {
            max_iters: 3,
            gtol: 0.0,
            ftol: 0.0,
            ..Default::default()
        };
        let r = minimize(fg, &[1.0, 2.0], &opts, &|| false).unwrap();
        assert_eq!((r.iterations, r.stop), (3, StopReason::MaxIterations));
        let r = minimize(fg, &[1.0, 2.0], &opts, &|| true).unwrap();
        assert_eq!((r.iterations, r.stop), (0, StopReason::Canceled));
    }
}
