//! `flowmatch eval DATASET_DIR --pairs FILE [--methods nn,zoomout,flow] [--pred-dir DIR]
//! [--out-dir DIR]`: run methods on every pair of a benchmark set and measure them (issue 5).
//!
//! Layouts (`/work/shared/data`):
//! - SCAPE: `DATASET/Meshes/NAME.off`, ground truth the identity on vertex ids;
//! - TOSCA-5k / FAUST-5k: `DATASET/vtx_5k/NAME.off`, ground truth `vtx_5k/corres/NAME.vts`
//!   (**1-based**, line j of A.vts and B.vts are the same point) and `NAME.sym.vts` when present.
//!
//! Methods: `nn`, `zoomout` and `flow` run through the library (fmap module and pipeline, one
//! basis and one descriptor C per pair shared by the three);
//! `--pred-dir DIR` adds external maps read from `DIR/SRC_TGT.json` (a vertex array, a
//! `{"face","bary"}` object, a `flowmatch match` result, or several `map_*` keys such as the
//! output of `peers/pyfm_baseline.py`), named `ext_<key>`.
//! Writes `OUT/pairs/SRC_TGT.json` (every map's [`MapMetrics`]), `OUT/aggregate.json` and the SVG
//! plots `OUT/errors.svg`, `OUT/errors_allowing_flips.svg` (with a symmetric ground truth),
//! `OUT/distortion.svg`, `OUT/area_ratio.svg`.

use super::CliResult;
use super::plot::{Chart, Series, line_chart_svg};
use crate::cancel::CancelToken;
use crate::fmap::{
    FmapOptions, ZoomOutOptions, descriptor_functional_map, pointmap_to_fmap, zoomout,
};
use crate::formats::vts::read_indices;
use crate::mesh::io::load_mesh;
use crate::mesh::validate::CleanMesh;
use crate::mesh::{Mesh, SurfacePoint};
use crate::metrics::{GeodesicCache, MapMetrics, MetricsOptions, maps_metrics, vertex_map_points};
use crate::pipeline::{BasisProvider, DirectBasis, GroundTruth};
use crate::spectral::{EigenOptions, Eigenbasis, SpectralError, compute_eigenbasis};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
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
}

/// Where meshes and ground truth live.
#[derive(Clone, Debug, PartialEq)]
pub enum Layout {
    /// `Meshes/NAME.off`, identity ground truth.
    Scape,
    /// `vtx_5k/NAME.off`, `vtx_5k/corres/NAME.vts` (1-based) and `NAME.sym.vts`.
    Vts,
}

impl Layout {
    pub fn detect(dir: &Path) -> Result<Layout, String> {
        if dir.join("Meshes").is_dir() {
            Ok(Layout::Scape)
        } else if dir.join("vtx_5k").is_dir() {
            Ok(Layout::Vts)
        } else {
            Err(format!(
                "{}: neither Meshes/ (SCAPE) nor vtx_5k/ (TOSCA/FAUST-5k) found",
                dir.display()
            ))
        }
    }
    pub fn mesh_path(&self, dir: &Path, name: &str) -> PathBuf {
        match self {
            Layout::Scape => dir.join("Meshes").join(format!("{name}.off")),
            Layout::Vts => dir.join("vtx_5k").join(format!("{name}.off")),
        }
    }
    /// The ground truth of a pair, 0-based, in input vertex ids.
    pub fn ground_truth(
        &self,
        dir: &Path,
        source: &str,
        target: &str,
    ) -> Result<GroundTruth, String> {
        match self {
            Layout::Scape => Ok(GroundTruth::Identity),
            Layout::Vts => {
                let c = dir.join("vtx_5k").join("corres");
                let rd = |p: PathBuf| read_indices(&p).map_err(|e| e.to_string());
                let sym = c.join(format!("{target}.sym.vts"));
                Ok(GroundTruth::Pairs {
                    source: rd(c.join(format!("{source}.vts")))?,
                    target: rd(c.join(format!("{target}.vts")))?,
                    target_sym: if sym.is_file() { Some(rd(sym)?) } else { None },
                })
            }
        }
    }
}

/// Rewrite a ground truth in input vertex ids into cleaned ids; pairs touching a removed
/// vertex are dropped (an identity becomes explicit pairs when anything was removed).
pub fn remap_ground_truth(gt: GroundTruth, source: &CleanMesh, target: &CleanMesh) -> GroundTruth {
    let unchanged = |c: &CleanMesh| {
        c.old_to_new
            .iter()
            .enumerate()
            .all(|(i, v)| *v == Some(i as u32))
    };
    if unchanged(source) && unchanged(target) {
        return gt;
    }
    let (s, t, sym): (Vec<u32>, Vec<u32>, Option<Vec<u32>>) = match gt {
        GroundTruth::Identity => {
            let v: Vec<u32> = (0..source.old_to_new.len() as u32).collect();
            (v.clone(), v, None)
        }
        GroundTruth::VertexMap(m) => ((0..m.len() as u32).collect(), m, None),
        GroundTruth::Pairs {
            source,
            target,
            target_sym,
        } => (source, target, target_sym),
    };
    let look = |c: &CleanMesh, v: u32| c.old_to_new.get(v as usize).copied().flatten();
    let (mut ns, mut nt, mut nsym) = (Vec::new(), Vec::new(), Vec::new());
    for (j, (&sj, &tj)) in s.iter().zip(&t).enumerate() {
        let a = look(source, sj);
        let b = look(target, tj);
        let c = sym
            .as_ref()
            .map(|x| x.get(j).and_then(|&v| look(target, v)));
        if let (Some(a), Some(b)) = (a, b) {
            match c {
                Some(None) => continue,
                Some(Some(c)) => nsym.push(c),
                None => {}
            }
            ns.push(a);
            nt.push(b);
        }
    }
    GroundTruth::Pairs {
        source: ns,
        target: nt,
        target_sym: sym.map(|_| nsym),
    }
}

/// Parse an external prediction file into named maps on the target (0-based input ids).
pub fn read_predictions(
    path: &Path,
    target: &Mesh,
) -> Result<Vec<(String, Vec<SurfacePoint>)>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let one = |x: &serde_json::Value, name: &str| -> Result<Vec<SurfacePoint>, String> {
        if let Some(arr) = x.as_array() {
            let vm: Option<Vec<u32>> = arr
                .iter()
                .map(|e| e.as_u64().and_then(|u| u32::try_from(u).ok()))
                .collect();
            let vm = vm.ok_or_else(|| format!("{name}: not an array of vertex indices"))?;
            return vertex_map_points(target, &vm).map_err(|e| format!("{name}: {e}"));
        }
        let face: Vec<u32> =
            serde_json::from_value(x["face"].clone()).map_err(|e| format!("{name}: face: {e}"))?;
        let bary: Vec<[f64; 3]> =
            serde_json::from_value(x["bary"].clone()).map_err(|e| format!("{name}: bary: {e}"))?;
        if face.len() != bary.len() {
            return Err(format!(
                "{name}: {} faces, {} barycentrics",
                face.len(),
                bary.len()
            ));
        }
        Ok(face
            .into_iter()
            .zip(bary)
            .map(|(face, bary)| SurfacePoint { face, bary })
            .collect())
    };
    let mut out = Vec::new();
    if let Some(obj) = v.as_object() {
        if obj.contains_key("face") {
            out.push(("ext".to_string(), one(&v, "ext")?));
        } else {
            for (k, x) in obj {
                if k.starts_with("map") && (x.is_array() || x.get("face").is_some()) {
                    let name = format!(
                        "ext_{}",
                        k.trim_start_matches("map").trim_start_matches('_')
                    );
                    let name = if name == "ext_" {
                        "ext".to_string()
                    } else {
                        name
                    };
                    out.push((name.clone(), one(x, &name)?));
                }
            }
        }
    } else {
        out.push(("ext".to_string(), one(&v, "ext")?));
    }
    if out.is_empty() {
        return Err(format!("{}: no map found", path.display()));
    }
    Ok(out)
}

/// Eigenbases computed once per pair and handed to `pipeline::run` (keyed by mesh content).
struct PairBases(Vec<(String, Arc<Eigenbasis>)>);

impl BasisProvider for PairBases {
    fn basis(&self, mesh: &Mesh, k: usize) -> Result<(Arc<Eigenbasis>, bool), SpectralError> {
        let h = mesh.content_hash();
        match self.0.iter().find(|(key, b)| *key == h && b.k() == k) {
            Some((_, b)) => Ok((b.clone(), true)),
            None => DirectBasis.basis(mesh, k),
        }
    }
}

/// The maps of the library methods for one pair, with seconds. Both bases and the descriptor
/// functional map C (`fmap::descriptor_functional_map`, default options) are computed once:
/// - `zoomout`: ZoomOut of C (`fmap::zoomout`, default 30 -> k in steps of 5), its vertex map;
/// - `flow` (with `initial` = T0) and `nn` (the NN conversion of C): one `pipeline::run` given
///   that C, those bases and T0 = `init` or Blended Intrinsic Maps computed here.
///
/// The seconds of a method include the bases and C.
fn library_maps(
    methods: &[String],
    source: &Mesh,
    target: &Mesh,
    init: Option<&[SurfacePoint]>,
    k: usize,
    blend: Option<(f64, &[u32], &[u32])>,
) -> Result<Vec<(String, Vec<SurfacePoint>, f64)>, String> {
    use crate::pipeline::{InitialMap, PipelineInput, PipelineOptions};
    if methods.is_empty() {
        return Ok(Vec::new());
    }
    let has = |m: &str| methods.iter().any(|x| x == m);
    let t = Instant::now();
    let eo = EigenOptions::default();
    let (bn, bm) = rayon::join(
        || compute_eigenbasis(source, k, &eo, &CancelToken::never()),
        || compute_eigenbasis(target, k, &eo, &CancelToken::never()),
    );
    let bn = Arc::new(bn.map_err(|e| format!("source basis: {e}"))?);
    let bm = Arc::new(bm.map_err(|e| format!("target basis: {e}"))?);
    let c = match blend {
        None => {
            descriptor_functional_map(
                source,
                &bn,
                target,
                &bm,
                &FmapOptions::default(),
                &CancelToken::never(),
            )
            .map_err(|e| format!("functional map: {e}"))?
            .0
        }
        Some((alpha, gt, sym)) => {
            let f = |m: &[u32]| pointmap_to_fmap(m, &bn, &bm, k, k).map_err(|e| e.to_string());
            let (cg, cs) = (f(gt)?, f(sym)?);
            faer::Mat::from_fn(k, k, |i, j| (1.0 - alpha) * cg[(i, j)] + alpha * cs[(i, j)])
        }
    };
    let common = t.elapsed().as_secs_f64();
    let mut out = Vec::new();
    if has("zoomout") {
        let t = Instant::now();
        let z = zoomout(c.as_ref(), &bn, &bm, &ZoomOutOptions::default())
            .map_err(|e| format!("zoomout: {e}"))?;
        let map = vertex_map_points(target, &z.map).map_err(|e| e.to_string())?;
        out.push((
            "zoomout".to_string(),
            map,
            common + t.elapsed().as_secs_f64(),
        ));
    }
    if !(has("flow") || has("nn")) {
        return Ok(out);
    }
    // T0: the given map, or Blended Intrinsic Maps computed here (as the pipeline would) so
    // that it is measured too: guided by the NN map of the descriptor C; plain BIM under
    // --fmap-blend, so that T0 is the same at every blend weight.
    let t = Instant::now();
    let bim;
    let init: &[SurfacePoint] = match init {
        Some(i) => i,
        None => {
            let guide = match blend {
                None => Some(
                    crate::fmap::nn_vertex_map(c.as_ref(), &bn, &bm)
                        .map_err(|e| format!("NN map of C (BIM's guide): {e}"))?,
                ),
                Some(_) => None,
            };
            bim = crate::bim::open::blended_intrinsic_map_open(
                source,
                target,
                &crate::bim::BimOptions::default(),
                guide.as_deref(),
                &CancelToken::never(),
            )
            .map_err(|e| format!("Blended Intrinsic Maps (T0): {e}"))?
            .0
            .map;
            &bim
        }
    };
    let t0_secs = t.elapsed().as_secs_f64();
    let input = PipelineInput {
        source: Arc::new(source.clone()),
        target: Arc::new(target.clone()),
        initial_map: Some(init).map(|p| InitialMap::Points {
            face: p.iter().map(|x| x.face).collect(),
            bary: p.iter().map(|x| x.bary).collect(),
        }),
        functional_map: Some(c),
        y_basis: None,
        ground_truth: None,
        options: PipelineOptions {
            k,
            metrics: false,
            ..Default::default()
        },
    };
    let bases = PairBases(vec![
        (source.content_hash(), bn.clone()),
        (target.content_hash(), bm.clone()),
    ]);
    let t = Instant::now();
    let r = crate::pipeline::run(&input, &bases, &|_, _| {}, &CancelToken::never())
        .map_err(|e| format!("pipeline: {e}"))?;
    let secs = common + t0_secs + t.elapsed().as_secs_f64();
    if has("flow") {
        let flow: Vec<SurfacePoint> = r.map.points();
        out.push(("flow".to_string(), flow, secs));
        out.push(("initial".to_string(), init.to_vec(), t0_secs));
    }
    if has("nn") {
        let nn: Vec<u32> = serde_json::from_value(r.baseline["nn"]["vertex"].clone())
            .map_err(|e| format!("pipeline baseline: {e}"))?;
        let nn = vertex_map_points(target, &nn).map_err(|e| e.to_string())?;
        out.push(("nn".to_string(), nn, f64::NAN));
    }
    Ok(out)
}

/// Dense vertex maps `(T_gt, S o T_gt)` (one target vertex per source vertex) from a ground
/// truth with a symmetric part: a source vertex without a pair takes the pair of the nearest
/// (Euclidean) source vertex that has one (the first pair of a repeated vertex).
pub fn dense_gt_and_symmetric(
    gt: &GroundTruth,
    source: &Mesh,
) -> Result<(Vec<u32>, Vec<u32>), String> {
    let GroundTruth::Pairs {
        source: s,
        target: t,
        target_sym: Some(sym),
    } = gt
    else {
        return Err("--fmap-blend needs a ground truth with a symmetric part (.sym.vts)".into());
    };
    let n = source.n_vertices();
    let mut pair = vec![usize::MAX; n];
    for (j, &v) in s.iter().enumerate() {
        if let Some(p) = pair.get_mut(v as usize)
            && *p == usize::MAX
        {
            *p = j;
        }
    }
    let covered: Vec<usize> = (0..n).filter(|&i| pair[i] != usize::MAX).collect();
    if covered.is_empty() {
        return Err("the ground truth covers no source vertex".into());
    }
    let d2 =
        |a: [f64; 3], b: [f64; 3]| crate::mesh::dot(crate::mesh::sub(a, b), crate::mesh::sub(a, b));
    let filled: Vec<usize> = (0..n)
        .map(|i| {
            if pair[i] != usize::MAX {
                return pair[i];
            }
            let p = source.vertices[i];
            let best = covered
                .iter()
                .copied()
                .min_by(|&a, &b| d2(source.vertices[a], p).total_cmp(&d2(source.vertices[b], p)))
                .unwrap_or(covered[0]);
            pair[best]
        })
        .collect();
    Ok((
        filled.iter().map(|&j| t[j]).collect(),
        filled.iter().map(|&j| sym[j]).collect(),
    ))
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
        let lib = library_maps(&methods, &src.mesh, &tgt.mesh, init, args.k, blend)?;
        maps.extend(lib);
        let t0 = Instant::now();
        let refs: Vec<&[SurfacePoint]> = maps.iter().map(|(_, m, _)| m.as_slice()).collect();
        let metrics = maps_metrics(
            &src.mesh,
            &tgt.mesh,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn predictions_in_every_format() {
        let m = crate::mesh::generate::icosphere(1);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a_b.json");
        std::fs::write(
            &p,
            r#"{"map_nn": [0, 1, 2], "map_zoomout": [2, 1, 0], "k": 150}"#,
        )
        .unwrap();
        let v = read_predictions(&p, &m).unwrap();
        let names: Vec<&str> = v.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["ext_nn", "ext_zoomout"]);
        assert_eq!(v[1].1[0].nearest_vertex(&m), 2);
        std::fs::write(&p, r#"{"face": [3], "bary": [[0.2, 0.3, 0.5]]}"#).unwrap();
        let v = read_predictions(&p, &m).unwrap();
        assert_eq!(v[0].1[0].face, 3);
        std::fs::write(&p, r#"[0, 99999]"#).unwrap();
        assert!(read_predictions(&p, &m).is_err());
    }

    fn ellipsoid() -> Mesh {
        let m = crate::mesh::generate::icosphere(3);
        let v = m
            .vertices
            .iter()
            .map(|p| [1.2 * p[0], 0.8 * p[1], 0.6 * p[2]])
            .collect();
        Mesh::new(v, m.faces)
    }

    #[test]
    fn zoomout_method_on_a_self_pair_is_the_identity() {
        // Same mesh on both sides: the descriptor C is diagonal-dominant and ZoomOut refines it
        // to the identity map (up to a few vertices near the symmetric ellipsoid's umbilics).
        let m = ellipsoid();
        let out = library_maps(&["zoomout".to_string()], &m, &m, None, 20, None).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].0, "zoomout");
        let right = out[0]
            .1
            .iter()
            .enumerate()
            .filter(|(i, p)| p.nearest_vertex(&m) as usize == *i)
            .count();
        assert!(
            right as f64 > 0.9 * m.n_vertices() as f64,
            "{right} of {} vertices mapped to themselves",
            m.n_vertices()
        );
    }

    #[test]
    fn blended_fmap_ground_truth_is_densified_by_nearest_pairs() {
        // Pairs on every other vertex of an ellipsoid, symmetric part the mirror x -> -x.
        let m = ellipsoid();
        let n = m.n_vertices();
        let mirror: Vec<u32> = (0..n)
            .map(|i| {
                let p = m.vertices[i];
                let q = [-p[0], p[1], p[2]];
                (0..n)
                    .min_by(|&a, &b| {
                        let d = |v: usize| crate::mesh::norm(crate::mesh::sub(m.vertices[v], q));
                        d(a).total_cmp(&d(b))
                    })
                    .unwrap() as u32
            })
            .collect();
        let src: Vec<u32> = (0..n as u32).step_by(2).collect();
        let gt = GroundTruth::Pairs {
            source: src.clone(),
            target: src.clone(),
            target_sym: Some(src.iter().map(|&v| mirror[v as usize]).collect()),
        };
        let (g, s) = dense_gt_and_symmetric(&gt, &m).unwrap();
        let h = (0..m.n_faces())
            .flat_map(|f| {
                let p = m.face_points(f);
                (0..3).map(move |c| crate::mesh::norm(crate::mesh::sub(p[c], p[(c + 1) % 3])))
            })
            .fold(0.0f64, f64::max);
        for i in 0..n {
            let d = crate::mesh::norm(crate::mesh::sub(m.vertices[g[i] as usize], m.vertices[i]));
            if i % 2 == 0 {
                assert_eq!(g[i] as usize, i);
                assert_eq!(s[i], mirror[i]);
            } else {
                assert!(d <= h + 1e-12, "vertex {i}: paired {d} away");
                assert_eq!(s[i], mirror[g[i] as usize]);
            }
        }
        assert!(dense_gt_and_symmetric(&GroundTruth::Identity, &m).is_err());
    }

    #[test]
    fn ground_truth_remap_drops_removed_vertices() {
        use crate::mesh::validate::{ValidationOptions, validate_and_clean};
        let mut m = crate::mesh::generate::icosphere(1);
        m.vertices.insert(0, [9.0, 9.0, 9.0]); // an unreferenced vertex 0
        for f in &mut m.faces {
            for v in f.iter_mut() {
                *v += 1;
            }
        }
        let c = validate_and_clean(&m, &ValidationOptions::default()).unwrap();
        assert_eq!(c.report.removed_unreferenced_vertices, 1);
        match remap_ground_truth(GroundTruth::Identity, &c, &c) {
            GroundTruth::Pairs { source, target, .. } => {
                assert_eq!(source.len(), m.n_vertices() - 1);
                assert_eq!(source, target);
                assert_eq!(source[0], 0);
            }
            other => panic!("{other:?}"),
        }
    }
}
