//! `flowmatch eval DATASET_DIR --pairs FILE [--methods nn,zoomout,flow] [--pred-dir DIR]
//! [--out-dir DIR]`: run methods on every pair of a benchmark set and measure them (issue 5).
//!
//! Dataset layouts: [`crate::eval::dataset`]. Methods: `nn`, `zoomout` and `flow` run through
//! the library ([`crate::eval::library_maps`]: one basis and one descriptor C per pair shared by
//! the three);
//! `--pred-dir DIR` adds external maps read from `DIR/SRC_TGT.json` (a vertex array, a
//! `{"face","bary"}` object, a `flowmatch match` result, or several `map_*` keys such as the
//! output of `peers/pyfm_baseline.py`), named `ext_<key>`.
//! Writes `OUT/pairs/SRC_TGT.json` (every map's [`MapMetrics`]), `OUT/aggregate.json` and the SVG
//! plots `OUT/errors.svg`, `OUT/errors_allowing_flips.svg` (with a symmetric ground truth),
//! `OUT/distortion.svg`, `OUT/area_ratio.svg`.

use super::CliResult;
use super::plot::{Chart, Series, line_chart_svg};
use crate::cancel::CancelToken;
use crate::eval::{
    Layout, dense_gt_and_symmetric, library_maps, read_predictions, remap_ground_truth,
};
use crate::mesh::io::load_mesh;
use crate::mesh::{MeshGeometry, SurfacePoint};
use crate::metrics::{GeodesicCache, MapMetrics, MetricsOptions, maps_metrics};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Dataset folder (SCAPE layout with Meshes/, or TOSCA/FAUST-5k layout with vtx_5k/).
    pub dataset: PathBuf,
    /// Pair list: one "SOURCE TARGET" (mesh names without extension) per line.
    #[arg(long)]
    pub pairs: PathBuf,
    /// Methods run through the library, comma-separated: nn, zoomout, flow (empty: none).
    #[arg(long, value_delimiter = ',', default_value = "nn,zoomout,flow")]
    pub methods: Vec<String>,
    /// Initial map T0 of the flow method: computed by the pipeline when absent, or
    /// `ext_<key>` to start from an external map of --pred-dir.
    #[arg(long)]
    pub init: Option<String>,
    /// Folder of external predictions SRC_TGT.json evaluated alongside.
    #[arg(long)]
    pub pred_dir: Option<PathBuf>,
    #[arg(long, default_value = "eval-out")]
    pub out_dir: PathBuf,
    /// Only the first N pairs.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Ground-truth points evaluated per pair (seeded subset; 0 = all).
    #[arg(long, default_value_t = 2000)]
    pub max_error_points: usize,
    /// Sampled sources of the distortion curve.
    #[arg(long, default_value_t = 32)]
    pub distortion_sources: usize,
    /// Also write OUT/pairs/SRC_TGT.points.json: per map, the evaluated source vertices and
    /// their errors.
    #[arg(long)]
    pub per_point: bool,
    /// Laplace-Beltrami basis size of the library methods.
    #[arg(long, default_value_t = 150)]
    pub k: usize,
    /// Paper §7.1: instead of the descriptor C, use `C = (1 - ALPHA) C_gt + ALPHA C_{S o gt}`,
    /// the functional maps (`fmap::pointmap_to_fmap`) of the ground truth and of its symmetric
    /// version (needs a `.sym.vts`; ground-truth pairs extended to every source vertex by the
    /// nearest covered source vertex).
    #[arg(long)]
    pub fmap_blend: Option<f64>,
    /// A model from `flowmatch learn` (as `match --model`): the library methods' C is the fit
    /// of Eq. (2) with its learned weights D, and the flow measures its objective on its Y_p;
    /// `--k` must be the model's k. Exclusive with `--fmap-blend`.
    #[arg(long)]
    pub model: Option<PathBuf>,
}

#[derive(Serialize)]
struct PairReport<'a> {
    source: &'a str,
    target: &'a str,
    n_source: usize,
    n_target: usize,
    ground_truth: &'static str,
    methods: BTreeMap<String, &'a MapMetrics>,
    method_seconds: BTreeMap<String, f64>,
    metrics_seconds: f64,
}

/// Per-method aggregate over pairs: means of the per-pair figures and mean curves.
#[derive(Serialize, Default, Clone)]
struct Aggregate {
    n_pairs: usize,
    mean_error: Option<f64>,
    median_error: Option<f64>,
    mean_error_allowing_flips: Option<f64>,
    /// Mean error against the symmetric ground truth alone (small for a flipped map).
    mean_error_symmetric_gt: Option<f64>,
    curve: Vec<[f64; 2]>,
    curve_allowing_flips: Vec<[f64; 2]>,
    distortion_t: Vec<f64>,
    distortion_r: Vec<f64>,
    /// Mean over pairs of the cumulative distribution of log10 area ratios at the histogram's
    /// upper bin edges.
    area_ratio_log10_cdf: Vec<[f64; 2]>,
    area_frac_above_10: f64,
    area_frac_below_0_1: f64,
    frac_flipped: f64,
    edge_stretch_p99: f64,
    edge_stretch_frac_above_5: f64,
    mean_seconds: f64,
    per_pair_mean_error: Vec<(String, f64)>,
}

fn add_curve(acc: &mut Vec<[f64; 2]>, c: &[[f64; 2]]) {
    if acc.is_empty() {
        acc.extend(c.iter().map(|p| [p[0], 0.0]));
    }
    for (a, p) in acc.iter_mut().zip(c) {
        a[1] += p[1];
    }
}

fn progress(done: usize, total: usize, what: &str) {
    let w = 30;
    let f = (done * w).checked_div(total).unwrap_or(w);
    eprint!(
        "\r[{}{}] {done}/{total} {what:<40}",
        "#".repeat(f),
        " ".repeat(w - f)
    );
    let _ = std::io::stderr().flush();
}

pub fn run(args: Args) -> CliResult {
    let layout = Layout::detect(&args.dataset)?;
    let model = args
        .model
        .as_deref()
        .map(super::fmap::read_model)
        .transpose()?;
    if let Some(m) = &model {
        m.fits(args.k, None)
            .map_err(|e| format!("--model: {e} (--k {})", args.k))?;
        if args.fmap_blend.is_some() {
            return Err("--model and --fmap-blend are exclusive".into());
        }
    }
    let pairs_text = std::fs::read_to_string(&args.pairs)
        .map_err(|e| format!("{}: {e}", args.pairs.display()))?;
    let mut pairs: Vec<(String, String)> = Vec::new();
    for (i, line) in pairs_text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        match f.as_slice() {
            [] => continue,
            [s, t, ..] => pairs.push((s.to_string(), t.to_string())),
            _ => {
                return Err(format!(
                    "{}: line {}: expected 'SOURCE TARGET'",
                    args.pairs.display(),
                    i + 1
                )
                .into());
            }
        }
    }
    if let Some(l) = args.limit {
        pairs.truncate(l);
    }
    let methods: Vec<String> = args
        .methods
        .iter()
        .map(|m| m.trim().to_string())
        .filter(|m| !m.is_empty())
        .collect();
    for m in &methods {
        if !["nn", "zoomout", "flow"].contains(&m.as_str()) {
            return Err(format!("unknown method '{m}' (nn, zoomout, flow)").into());
        }
    }
    if methods.is_empty() && args.pred_dir.is_none() {
        return Err("nothing to evaluate: give --methods and/or --pred-dir".into());
    }
    std::fs::create_dir_all(args.out_dir.join("pairs"))?;
    let opts = MetricsOptions {
        max_error_points: args.max_error_points,
        distortion_sources: args.distortion_sources,
        ..Default::default()
    };
    let cache = GeodesicCache::new(4);
    let cancel = CancelToken::never();
    let mut agg: BTreeMap<String, Aggregate> = BTreeMap::new();
    let mut any_sym = false;
    let total = pairs.len();
    for (done, (sname, tname)) in pairs.iter().enumerate() {
        progress(done, total, &format!("{sname} -> {tname}"));
        let load = |n: &str| load_mesh(&layout.mesh_path(&args.dataset, n), None);
        let src = load(sname)?;
        let tgt = load(tname)?;
        let gt = remap_ground_truth(
            layout.ground_truth(&args.dataset, sname, tname)?,
            &src,
            &tgt,
        );
        let mut maps: Vec<(String, Vec<SurfacePoint>, f64)> = Vec::new();
        if let Some(dir) = &args.pred_dir {
            let cands = [
                dir.join(format!("{sname}_{tname}.json")),
                dir.join(format!("{sname}-{tname}.json")),
            ];
            let p = cands.iter().find(|p| p.is_file()).ok_or_else(|| {
                format!("no prediction {} in {}", cands[0].display(), dir.display())
            })?;
            let untouched = src.report.removed_unreferenced_vertices == 0
                && tgt.report.removed_unreferenced_vertices == 0;
            if !untouched {
                return Err(format!(
                    "{sname}/{tname}: cleaning removed vertices; external maps would not line up"
                )
                .into());
            }
            for (name, m) in read_predictions(p, &tgt.mesh)? {
                maps.push((name, m, f64::NAN));
            }
        }
        let init: Option<&[SurfacePoint]> = match &args.init {
            Some(i) => Some(
                maps.iter()
                    .find(|(n, _, _)| n == i)
                    .map(|(_, m, _)| m.as_slice())
                    .ok_or_else(|| {
                        format!("--init {i}: no such external map for {sname}_{tname}")
                    })?,
            ),
            None => None,
        };
        let dense = match args.fmap_blend {
            Some(_) => {
                Some(dense_gt_and_symmetric(&gt, &src.mesh).map_err(|e| format!("{sname}: {e}"))?)
            }
            None => None,
        };
        let blend = args
            .fmap_blend
            .zip(dense.as_ref())
            .map(|(a, (g, s))| (a, g.as_slice(), s.as_slice()));
        let lib = library_maps(
            &methods,
            &src.mesh,
            &tgt.mesh,
            init,
            args.k,
            blend,
            model.as_ref(),
        )?;
        maps.extend(lib);
        let t0 = Instant::now();
        let refs: Vec<&[SurfacePoint]> = maps.iter().map(|(_, m, _)| m.as_slice()).collect();
        let metrics = maps_metrics(
            &MeshGeometry::new(&src.mesh),
            &MeshGeometry::new(&tgt.mesh),
            &refs,
            Some(&gt),
            &opts,
            &cache,
            &cancel,
        )
        .map_err(|e| format!("{sname} -> {tname}: {e}"))?;
        let metrics_seconds = t0.elapsed().as_secs_f64();
        let report = PairReport {
            source: sname,
            target: tname,
            n_source: src.mesh.n_vertices(),
            n_target: tgt.mesh.n_vertices(),
            ground_truth: match layout {
                Layout::Scape => "identity",
                Layout::Vts => "vts",
            },
            methods: maps
                .iter()
                .zip(&metrics)
                .map(|((n, _, _), m)| (n.clone(), m))
                .collect(),
            method_seconds: maps
                .iter()
                .filter(|(_, _, s)| s.is_finite())
                .map(|(n, _, s)| (n.clone(), *s))
                .collect(),
            metrics_seconds,
        };
        std::fs::write(
            args.out_dir
                .join("pairs")
                .join(format!("{sname}_{tname}.json")),
            serde_json::to_string_pretty(&report)?,
        )?;
        if args.per_point {
            let pp: BTreeMap<&str, serde_json::Value> = maps
                .iter()
                .zip(&metrics)
                .filter_map(|((n, _, _), m)| {
                    m.geodesic_error.as_ref().map(|e| {
                        (
                            n.as_str(),
                            serde_json::json!({"source_vertex": e.points, "error": e.per_point}),
                        )
                    })
                })
                .collect();
            std::fs::write(
                args.out_dir
                    .join("pairs")
                    .join(format!("{sname}_{tname}.points.json")),
                serde_json::to_string(&pp)?,
            )?;
        }
        for ((name, _, secs), m) in maps.iter().zip(&metrics) {
            let a = agg.entry(name.clone()).or_default();
            a.n_pairs += 1;
            if let Some(e) = &m.geodesic_error {
                *a.mean_error.get_or_insert(0.0) += e.direct.mean;
                *a.median_error.get_or_insert(0.0) += e.direct.median;
                add_curve(&mut a.curve, &e.direct.curve);
                a.per_pair_mean_error
                    .push((format!("{sname}_{tname}"), e.direct.mean));
                if let Some(f) = &e.allowing_flips {
                    any_sym = true;
                    *a.mean_error_allowing_flips.get_or_insert(0.0) += f.mean;
                    if let Some(m) = e.symmetric_only_mean {
                        *a.mean_error_symmetric_gt.get_or_insert(0.0) += m;
                    }
                    add_curve(&mut a.curve_allowing_flips, &f.curve);
                }
            }
            if a.distortion_r.is_empty() {
                a.distortion_t = m.distortion.t.clone();
                a.distortion_r = vec![0.0; m.distortion.r.len()];
            }
            for (x, r) in a.distortion_r.iter_mut().zip(&m.distortion.r) {
                *x += r;
            }
            let h = &m.area_ratio.histogram;
            let mut cdf = Vec::with_capacity(h.fraction.len());
            let mut c = 0.0;
            for (k, f) in h.fraction.iter().enumerate() {
                c += f;
                cdf.push([h.edges[k + 1], c]);
            }
            add_curve(&mut a.area_ratio_log10_cdf, &cdf);
            a.area_frac_above_10 += m.area_ratio.frac_above_10;
            a.area_frac_below_0_1 += m.area_ratio.frac_below_0_1;
            a.frac_flipped += m.area_ratio.frac_flipped;
            a.edge_stretch_p99 += m.edge_stretch.p99;
            a.edge_stretch_frac_above_5 += m.edge_stretch.frac_above_5;
            if secs.is_finite() {
                a.mean_seconds += secs;
            }
        }
    }
    progress(total, total, "done");
    eprintln!();
    for a in agg.values_mut() {
        let n = a.n_pairs.max(1) as f64;
        for v in [
            &mut a.mean_error,
            &mut a.median_error,
            &mut a.mean_error_allowing_flips,
            &mut a.mean_error_symmetric_gt,
        ]
        .into_iter()
        .flatten()
        {
            *v /= n;
        }
        for c in [
            &mut a.curve,
            &mut a.curve_allowing_flips,
            &mut a.area_ratio_log10_cdf,
        ] {
            for p in c.iter_mut() {
                p[1] /= n;
            }
        }
        for r in &mut a.distortion_r {
            *r /= n;
        }
        for v in [
            &mut a.area_frac_above_10,
            &mut a.area_frac_below_0_1,
            &mut a.frac_flipped,
            &mut a.edge_stretch_p99,
            &mut a.edge_stretch_frac_above_5,
            &mut a.mean_seconds,
        ] {
            *v /= n;
        }
    }
    std::fs::write(
        args.out_dir.join("aggregate.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "dataset": args.dataset.display().to_string(),
            "pairs": pairs.len(),
            "max_error_points": args.max_error_points,
            "distortion_sources": args.distortion_sources,
            "fmap_blend": args.fmap_blend,
            "methods": agg,
        }))?,
    )?;
    write_plots(&args.out_dir, &agg, any_sym)?;
    for (name, a) in &agg {
        println!(
            "{name:>16}: mean error {}  vs symmetric gt {}  stretch>5 {:.4}  p99 {:.2}  area>10 {:.4}  flipped {:.4}",
            a.mean_error.map_or("-".into(), |e| format!("{e:.4}")),
            a.mean_error_symmetric_gt
                .map_or("-".into(), |e| format!("{e:.4}")),
            a.edge_stretch_frac_above_5,
            a.edge_stretch_p99,
            a.area_frac_above_10,
            a.frac_flipped
        );
    }
    println!("wrote {}", args.out_dir.display());
    Ok(())
}

fn write_plots(dir: &Path, agg: &BTreeMap<String, Aggregate>, any_sym: bool) -> CliResult {
    let series = |f: &dyn Fn(&Aggregate) -> Vec<[f64; 2]>| -> Vec<Series> {
        agg.iter()
            .map(|(n, a)| Series {
                name: n.clone(),
                points: f(a),
                dashed: n.starts_with("ext"),
            })
            .filter(|s| !s.points.is_empty())
            .collect()
    };
    let mut charts = vec![(
        "errors.svg",
        Chart {
            title: "Cumulative geodesic error".into(),
            x_label: "geodesic error / sqrt(area)".into(),
            y_label: "fraction of points".into(),
            x_range: (0.0, 0.25),
            y_range: (0.0, 1.0),
            diagonal: false,
            series: series(&|a| a.curve.clone()),
        },
    )];
    if any_sym {
        charts.push((
            "errors_allowing_flips.svg",
            Chart {
                title: "Cumulative geodesic error, allowing flips".into(),
                x_label: "geodesic error / sqrt(area)".into(),
                y_label: "fraction of points".into(),
                x_range: (0.0, 0.25),
                y_range: (0.0, 1.0),
                diagonal: false,
                series: series(&|a| a.curve_allowing_flips.clone()),
            },
        ));
    }
    let rmax = agg
        .values()
        .flat_map(|a| a.distortion_r.iter().copied())
        .fold(0.0f64, f64::max)
        .max(0.1);
    let tmax = agg
        .values()
        .filter_map(|a| a.distortion_t.last().copied())
        .fold(0.0f64, f64::max)
        .max(0.1);
    charts.push((
        "distortion.svg",
        Chart {
            title: "Distortion r(t) (Eq. 10), mean over pairs".into(),
            x_label: "t = d_N(x, y) / sqrt(area N)".into(),
            y_label: "max d_M(Tx, Ty) / sqrt(area M)".into(),
            x_range: (0.0, tmax),
            y_range: (0.0, rmax.min(3.0 * tmax)),
            diagonal: true,
            series: series(&|a| {
                a.distortion_t
                    .iter()
                    .zip(&a.distortion_r)
                    .map(|(&t, &r)| [t, r])
                    .collect()
            }),
        },
    ));
    charts.push((
        "area_ratio.svg",
        Chart {
            title: "Triangle area ratios (cumulative)".into(),
            x_label: "log10(mapped area / source area), area-normalised".into(),
            y_label: "fraction of triangles".into(),
            x_range: (-2.0, 2.0),
            y_range: (0.0, 1.0),
            diagonal: false,
            series: series(&|a| a.area_ratio_log10_cdf.clone()),
        },
    ));
    for (file, c) in charts {
        std::fs::write(dir.join(file), line_chart_svg(&c))?;
    }
    Ok(())
}
