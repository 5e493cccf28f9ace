//! Per-shape sampling for BIM (NOTES-algorithms §1.1 step 2): approximate average geodesic
//! distance (AGD), its local maxima as feature points, and farthest-point samples.

use super::geodesic::EdgeGraph;
use crate::cancel::{CancelToken, Canceled};
use rayon::prelude::*;

/// `AGD(v) ≈ mean_s d(v, s)` over `count` farthest-point samples `s` (equal weights: FPS samples
/// are nearly uniform in area). `Err(Canceled)` when canceled.
pub fn average_geodesic_distance(
    graph: &EdgeGraph,
    count: usize,
    cancel: &CancelToken,
) -> Result<Vec<f64>, Canceled> {
    let n = graph.n_vertices();
    let (samples, _) = graph.farthest_points(0, count.max(1));
    let rows: Vec<Vec<f64>> = samples
        .par_iter()
        .map(|&s| {
            if cancel.is_canceled() {
                Vec::new()
            } else {
                graph.distances_from(s)
            }
        })
        .collect();
    cancel.check()?;
    let mut agd = vec![0.0; n];
    for row in &rows {
        for (a, d) in agd.iter_mut().zip(row) {
            *a += d / samples.len() as f64;
        }
    }
    Ok(agd)
}

/// Feature points: vertices whose AGD is maximal within geodesic `radius`, at least `radius`
/// apart, in decreasing AGD order, at most `max_count`.
pub fn agd_maxima(graph: &EdgeGraph, agd: &[f64], radius: f64, max_count: usize) -> Vec<usize> {
    let n = graph.n_vertices();
    let mut cand: Vec<usize> = (0..n)
        .filter(|&v| graph.neighbours(v).all(|(u, _)| agd[v] >= agd[u]))
        .collect();
    cand.sort_by(|&a, &b| agd[b].total_cmp(&agd[a]));
    let mut scratch = vec![f64::INFINITY; n];
    let mut chosen: Vec<usize> = Vec::new();
    for v in cand {
        if chosen.len() >= max_count {
            break;
        }
        let ball = graph.ball(v, radius, &mut scratch);
        let is_max = ball.iter().all(|&(u, _)| agd[u as usize] <= agd[v]);
        let far = !ball.iter().any(|&(u, _)| chosen.contains(&(u as usize)));
        if is_max && far {
            chosen.push(v);
        }
    }
    chosen
}
