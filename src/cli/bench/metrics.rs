//! `flowmatch bench metrics SOURCE TARGET`: time all metrics of a match result (three maps:
//! flow, initial, NN, as in every `match` result) and compare with the whole match time.
//!
//! The maps come from `--pred FILE` (an `eval`-style prediction file: `map_*` keys or a
//! `flowmatch match` result) or, without it, from one `pipeline::run` in the same invocation
//! (default options, metrics on, the given ground truth): its own `metrics` stage over total is
//! printed, and its flow and NN maps are re-timed below against the match time without the
//! metrics stage. With `--pred`, the match time is `timings_s.total` of a match result, or
//! `--match-seconds`. Reported: the stages (two factorisations per mesh, geodesic errors,
//! distortion, area/stretch) and the ratio metrics / match.

use crate::cancel::CancelToken;
use crate::cli::CliResult;
use crate::eval::read_predictions;
use crate::formats::vts::read_ground_truth;
use crate::mesh::io::load_mesh;
use crate::mesh::{MeshGeometry, SurfacePoint};
use crate::metrics::error::{EvalPairs, geodesic_errors};
use crate::metrics::{
    GeodesicCache, HeatGeodesics, MetricsOptions, distortion::distortion_curves, maps_metrics,
    quality::area_and_stretch,
};
use crate::pipeline::{DirectBasis, InitialMap, PipelineInput, PipelineOptions};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    pub source: PathBuf,
    pub target: PathBuf,
    /// Maps to measure (eval prediction formats); the first three are used.
    #[arg(long)]
    pub pred: Option<PathBuf>,
    /// Ground truth: identity | FILE | SRC.vts:TGT.vts[:TGT.sym.vts].
    #[arg(long, default_value = "identity")]
    pub ground_truth: String,
    /// Whole-match time to compare with when --pred is not a match result.
    #[arg(long)]
    pub match_seconds: Option<f64>,
    /// Initial map for the pipeline run (0-based vertex map file or .vts), when no --pred.
    #[arg(long)]
    pub init: Option<PathBuf>,
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
}

pub fn run(args: Args) -> CliResult {
    let src = load_mesh(&args.source, None)?;
    let tgt = load_mesh(&args.target, None)?;
    let gt = read_ground_truth(&args.ground_truth)?;
    let opts = MetricsOptions::default();
    let cancel = CancelToken::never();
    let (maps, match_seconds): (Vec<(String, Vec<SurfacePoint>)>, Option<f64>) = match &args.pred {
        Some(p) => {
            let mut total = args.match_seconds;
            if let Ok(text) = std::fs::read_to_string(p)
                && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text)
                && let Some(t) = v["timings_s"]["total"].as_f64()
            {
                total = total.or(Some(t));
            }
            let mut m = read_predictions(p, &tgt.mesh)?;
            m.truncate(3);
            (m, total)
        }
        None => {
            let initial_map = match &args.init {
                Some(p) => Some(InitialMap::Vertex {
                    vertex: crate::formats::vts::read_indices(p)?,
                }),
                None => None,
            };
            let input = PipelineInput {
                source: Arc::new(src.mesh.clone()),
                target: Arc::new(tgt.mesh.clone()),
                initial_map,
                functional_map: None,
                y_basis: None,
                model: None,
                ground_truth: Some(gt.clone()),
                options: PipelineOptions::default(),
            };
            let t0 = Instant::now();
            let r = crate::pipeline::run(&input, &DirectBasis, &|_, _| {}, &cancel)?;
            let secs = t0.elapsed().as_secs_f64();
            let stage = |k: &str| r.timings_s.get(k).unwrap_or(f64::NAN);
            println!(
                "  match (pipeline::run, metrics of flow/T0/NN included): total {:.3} s, metrics stage {:.3} s, metrics / total = {:.3}",
                stage("total"),
                stage("metrics"),
                stage("metrics") / stage("total")
            );
            let flow: Vec<SurfacePoint> = r.map.points();
            let nn = crate::metrics::vertex_map_points(&tgt.mesh, &r.baseline.nn.vertex)?;
            // The match time without its own metrics stage, as the denominator below.
            let metrics_stage = stage("metrics");
            (
                vec![("flow".into(), flow), ("nn".into(), nn)],
                Some(
                    secs - if metrics_stage.is_finite() {
                        metrics_stage
                    } else {
                        0.0
                    },
                ),
            )
        }
    };
    println!(
        "bench metrics: {} ({} v) -> {} ({} v), {} maps, {} error points, {} distortion sources",
        args.source.display(),
        src.mesh.n_vertices(),
        args.target.display(),
        tgt.mesh.n_vertices(),
        maps.len(),
        opts.max_error_points,
        opts.distortion_sources
    );
    let refs: Vec<&[SurfacePoint]> = maps.iter().map(|(_, m)| m.as_slice()).collect();
    let mut best = [f64::INFINITY; 5];
    for _ in 0..args.repeat.max(1) {
        let t = Instant::now();
        let sg = HeatGeodesics::new(&src.mesh, &opts.heat)?;
        let tg = HeatGeodesics::new(&tgt.mesh, &opts.heat)?;
        let t_fact = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let pairs = EvalPairs::from_ground_truth(
            &gt,
            src.mesh.n_vertices(),
            tgt.mesh.n_vertices(),
            opts.max_error_points,
            opts.seed,
        )?;
        geodesic_errors(&tgt.mesh, &tg, &pairs, &refs, &cancel)?;
        let t_err = t.elapsed().as_secs_f64();
        let t = Instant::now();
        distortion_curves(&src.mesh, &tgt.mesh, &sg, &tg, &refs, &opts, &cancel)?;
        let t_dist = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (gs, gm) = (MeshGeometry::new(&src.mesh), MeshGeometry::new(&tgt.mesh));
        for m in &refs {
            area_and_stretch(&gs, &gm, m);
        }
        let t_area = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let cache = GeodesicCache::default();
        maps_metrics(
            &MeshGeometry::new(&src.mesh),
            &MeshGeometry::new(&tgt.mesh),
            &refs,
            Some(&gt),
            &opts,
            &cache,
            &cancel,
        )?;
        let t_all = t.elapsed().as_secs_f64();
        for (b, v) in best.iter_mut().zip([t_fact, t_err, t_dist, t_area, t_all]) {
            *b = b.min(v);
        }
    }
    println!("  factorisations (2 meshes x 2): {:>8.3} s", best[0]);
    println!(
        "  geodesic errors ({} maps):      {:>8.3} s",
        refs.len(),
        best[1]
    );
    println!(
        "  distortion ({} maps):           {:>8.3} s",
        refs.len(),
        best[2]
    );
    println!("  area ratios + edge stretch:     {:>8.3} s", best[3]);
    println!(
        "  all metrics (maps_metrics):     {:>8.3} s  (min of {})",
        best[4],
        args.repeat.max(1)
    );
    match match_seconds {
        Some(m) => println!(
            "  whole match: {m:.3} s; metrics / match = {:.3} (target < 0.1)",
            best[4] / m
        ),
        None => println!("  no match time given (--match-seconds or a match result as --pred)"),
    }
    Ok(())
}
