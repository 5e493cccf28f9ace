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
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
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

fn ginf(g: &[f64]) -> f64 {
    g.iter().fold(0.0f64, |m, v| m.max(v.abs()))
}

/// The stop tests at the top of an iteration, in order: gradient (`g` the free gradient),
/// iteration count, cancel.
fn stop_before_step(
    g: &[f64],
    f: f64,
    iters: usize,
    opts: &LbfgsOptions,
    canceled: &dyn Fn() -> bool,
) -> Option<StopReason> {
    if ginf(g) <= opts.gtol * f.abs().max(1.0) {
        Some(StopReason::GradientTolerance)
    } else if iters >= opts.max_iters {
        Some(StopReason::MaxIterations)
    } else if canceled() {
        Some(StopReason::Canceled)
    } else {
        None
    }
}

/// `H g` by the two-loop recursion over the pairs `(s, y)` (oldest first), `H_0 = gamma I`
/// with `gamma = s.y / y.y` of the newest pair (`1 / |g|` without history).
fn two_loop(g: &[f64], hist_s: &[Vec<f64>], hist_y: &[Vec<f64>]) -> Vec<f64> {
    let mut q = g.to_vec();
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
        _ => 1.0 / ginf(g).max(1e-300).max(dotv(g, g).sqrt()),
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
    q
}

/// Keeps the newest `memory` pairs `(s, y)` with enough curvature (`s.y > 0`).
fn remember(
    hist: (&mut Vec<Vec<f64>>, &mut Vec<Vec<f64>>),
    s: Vec<f64>,
    y: Vec<f64>,
    memory: usize,
) {
    let (hist_s, hist_y) = hist;
    if dotv(&s, &y) > 1e-12 * dotv(&y, &y).sqrt() * dotv(&s, &s).sqrt() {
        hist_s.push(s);
        hist_y.push(y);
        if hist_s.len() > memory {
            hist_s.remove(0);
            hist_y.remove(0);
        }
    }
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
    let stop = loop {
        if let Some(r) = stop_before_step(&g, f, iters, opts, canceled) {
            break r;
        }
        let q = two_loop(&g, &hist_s, &hist_y);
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
        remember((&mut hist_s, &mut hist_y), s, y, opts.memory);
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

/// Minimise `fg` over the box `x >= lower` from `x0` (projected onto the box first): a
/// projected L-BFGS (the L-BFGS-B idea without its Cauchy point). Each iteration fixes the
/// variables at their bound whose gradient pushes outwards, takes the two-loop direction on the
/// free ones, and backtracks (Armijo, halving) along the projected path
/// `x(t) = max(lower, x + t d)`. Stops when the projected gradient
/// (`min(g_j, 0)` at a bound, `g_j` elsewhere) satisfies `gtol`, or on `ftol`, the caps or
/// `canceled()` (polled once per iteration).
pub fn minimize_bounded<E>(
    mut fg: impl FnMut(&[f64]) -> Result<(f64, Vec<f64>), E>,
    x0: &[f64],
    lower: &[f64],
    opts: &LbfgsOptions,
    canceled: &dyn Fn() -> bool,
) -> Result<LbfgsResult, E> {
    let project = |x: &[f64]| -> Vec<f64> { x.iter().zip(lower).map(|(a, l)| a.max(*l)).collect() };
    let mut x = project(x0);
    let (mut f, mut g) = fg(&x)?;
    let mut evals = 1;
    let initial_f = f;
    let mut trace = vec![f];
    let (mut hist_s, mut hist_y): (Vec<Vec<f64>>, Vec<Vec<f64>>) = (Vec::new(), Vec::new());
    let mut iters = 0;
    let stop = loop {
        // bound-held variables: at the bound with the gradient pushing outwards
        let held: Vec<bool> = x
            .iter()
            .zip(lower)
            .zip(&g)
            .map(|((a, l), gj)| a <= l && *gj > 0.0)
            .collect();
        let free_g: Vec<f64> = g
            .iter()
            .zip(&held)
            .map(|(gj, h)| if *h { 0.0 } else { *gj })
            .collect();
        if let Some(r) = stop_before_step(&free_g, f, iters, opts, canceled) {
            break r;
        }
        let q = two_loop(&free_g, &hist_s, &hist_y);
        let mut d: Vec<f64> = q
            .iter()
            .zip(&held)
            .map(|(v, h)| if *h { 0.0 } else { -v })
            .collect();
        if dotv(&free_g, &d) >= 0.0 {
            hist_s.clear();
            hist_y.clear();
            d = free_g.iter().map(|v| -v).collect();
        }
        let mut t = 1.0;
        let mut accepted = None;
        for _ in 0..opts.max_linesearch {
            let xt = project(&x.iter().zip(&d).map(|(a, b)| a + t * b).collect::<Vec<_>>());
            let (ft, gt) = fg(&xt)?;
            evals += 1;
            let step: Vec<f64> = xt.iter().zip(&x).map(|(a, b)| a - b).collect();
            if ft.is_finite() && ft <= f + 1e-4 * dotv(&g, &step) {
                accepted = Some((xt, ft, gt, step));
                break;
            }
            t *= 0.5;
        }
        let Some((xn, fnew, gn, s)) = accepted else {
            break StopReason::LineSearchFailed;
        };
        let y: Vec<f64> = gn.iter().zip(&g).map(|(a, b)| a - b).collect();
        let fprev = f;
        x = xn;
        f = fnew;
        g = gn;
        iters += 1;
        trace.push(f);
        remember((&mut hist_s, &mut hist_y), s, y, opts.memory);
        if fprev - f <= opts.ftol * f.abs().max(1.0) {
            break StopReason::FunctionTolerance;
        }
    };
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

    #[test]
    fn bounded_minimum_of_a_quadratic_is_the_box_projection_of_the_kkt_point() {
        // f = sum_j c_j (x_j - t_j)^2 + 0.3 (x_0 - x_1)^2 over x >= 0; with t = (1, -2, 0.5, -1)
        // the coupled pair and the free coordinate give the KKT point checked below.
        let t = [1.0, -2.0, 0.5, -1.0];
        let c = [1.0, 2.0, 3.0, 0.5];
        let fg = |x: &[f64]| -> Result<(f64, Vec<f64>), ()> {
            let mut f = 0.3 * (x[0] - x[1]).powi(2);
            let mut g = vec![0.0; 4];
            for j in 0..4 {
                f += c[j] * (x[j] - t[j]).powi(2);
                g[j] = 2.0 * c[j] * (x[j] - t[j]);
            }
            g[0] += 0.6 * (x[0] - x[1]);
            g[1] -= 0.6 * (x[0] - x[1]);
            Ok((f, g))
        };
        let opts = LbfgsOptions {
            gtol: 1e-12,
            ftol: 0.0,
            ..Default::default()
        };
        let r = minimize_bounded(fg, &[2.0, 2.0, 2.0, 2.0], &[0.0; 4], &opts, &|| false).unwrap();
        // x_1 = x_3 = 0 at the bound; x_0 solves 2 (x_0 - 1) + 0.6 x_0 = 0; x_2 = 0.5.
        let want = [2.0 / 2.6, 0.0, 0.5, 0.0];
        for (j, (x, w)) in r.x.iter().zip(want).enumerate() {
            assert!((x - w).abs() < 1e-8, "{j}: {x} vs {w}");
        }
        assert!(matches!(
            r.stop,
            StopReason::GradientTolerance | StopReason::FunctionTolerance
        ));
        // the bound-held gradients push outwards
        let (_, g) = fg(&r.x).unwrap();
        assert!(g[1] > 0.0 && g[3] > 0.0);
    }
}
