//! `flowmatch bench pipeline SOURCE TARGET [--subdivide N] [--k 150] [--fields 50] [--cached]
//! [--options JSON] [--peer peers/pyfm_baseline.py | --no-peer]`: one whole `flowmatch match`
//! job (default options, or `--options` over them) with the seconds and the peak resident memory of every stage, and in the same
//! invocation pyFM's pipeline (eigenbases, descriptors, fit, ZoomOut 30 -> k;
//! `pyfm_baseline.py --zoomout`) on the same meshes.
//!
//! `--subdivide N` applies N 1-to-4 midpoint subdivisions to both meshes first (12.5k -> 50k ->
//! 200k vertices for SCAPE); the meshes given to the peer are written as OFF files to the work
//! directory, so both sides see the same meshes. `--cached` runs the job a second time with the
//! eigenbases and the target's field set of the first run kept, as the service's second job on
//! the same meshes.
//!
//! The timed job runs without a ground truth, as a user's job does (its metrics stage then
//! measures distortion only: on a 200k pair the geodesic errors of its four maps took 22 s, a
//! third of the job); with `--identity` the final map's mean geodesic error is measured after
//! the job by the same evaluator (`mean_error`, untimed: `evaluation_s`). pyFM's time does not
//! include an evaluation either.
//!
//! `--identity` after subdivision ([`identity_after_subdivision`]): vertex i <-> i holds for the
//! original vertices; the new (edge-midpoint) vertices correspond only when both meshes had the
//! same faces. SCAPE's meshes share their vertices but not their triangulations (mesh000 and
//! mesh037 differ in 7918 of 24998 faces), so there only the original vertices are ground truth:
//! with all vertices counted, the 50k pair's mean error read 0.139 where the map's error on the
//! original vertices is that of the 12.5k pair.
//!
//! Peak memory per stage: at each stage change the process's high-water mark is reset (`5` written
//! to `/proc/self/clear_refs`) and read (`VmHWM`) when the stage ends, so each figure is that
//! stage's own peak (resident memory held from earlier stages included). The peer's peak is
//! `/usr/bin/time -f %M` of its process. Prints one JSON object.

use super::eigen::peak_rss_bytes;
use crate::cancel::CancelToken;
use crate::cli::CliResult;
use crate::mesh::generate::subdivide_midpoint;
use crate::mesh::io::{MeshFormat, load_mesh, write_mesh};
use crate::mesh::{Mesh, SurfacePoint};
use crate::pipeline::{
    BasisProvider, DirectBasis, FieldBasisKind, FieldSet, GroundTruth, PipelineError,
    PipelineInput, PipelineOptions, Stage, run as run_job,
};
use crate::service::field_cache::{FieldCache, field_key};
use crate::spectral::{Eigenbasis, SpectralError};
use serde_json::{Value, json};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Source mesh (.obj, .off, .ply).
    pub source: PathBuf,
    /// Target mesh.
    pub target: PathBuf,
    /// Apply this many 1-to-4 midpoint subdivisions to both meshes first.
    #[arg(long, default_value_t = 0)]
    pub subdivide: usize,
    #[arg(long, default_value_t = 150)]
    pub k: usize,
    #[arg(long, default_value_t = 50)]
    pub fields: usize,
    /// Also report geodesic errors against the identity (meshes of the same connectivity).
    #[arg(long)]
    pub identity: bool,
    /// Run the job a second time reusing the first run's eigenbases and field set.
    #[arg(long)]
    pub cached: bool,
    /// The pyFM pipeline script (peers/pyfm_baseline.py of the shared peers).
    #[arg(long, default_value = "../shared/peers/pyfm_baseline.py")]
    pub peer: PathBuf,
    /// Skip the peer.
    #[arg(long)]
    pub no_peer: bool,
    /// Python interpreter for the peer.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Directory for the peer's meshes and output (default: a fresh one under the temp dir).
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
    /// Write our result JSON here as well.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Job options as a JSON object, as `flowmatch match --options` (applied over `--k` and
    /// `--fields`; e.g. `{"multiresolution": {"enabled": false}}` for the full-resolution path).
    #[arg(long)]
    pub options: Option<String>,
}

/// Eigenbases and field sets kept in memory across runs (the service's caches, one process).
struct Kept {
    bases: Mutex<HashMap<(String, usize), Arc<Eigenbasis>>>,
    fields: FieldCache,
}

impl BasisProvider for Kept {
    fn basis(&self, mesh: &Mesh, k: usize) -> Result<(Arc<Eigenbasis>, bool), SpectralError> {
        let key = (mesh.content_hash(), k);
        if let Some(b) = self.bases.lock().ok().and_then(|g| g.get(&key).cloned()) {
            return Ok((b, true));
        }
        let (b, _) = DirectBasis.basis(mesh, k)?;
        if let Ok(mut g) = self.bases.lock() {
            g.insert(key, b.clone());
        }
        Ok((b, false))
    }

    fn field_set(
        &self,
        basis: &Eigenbasis,
        kind: FieldBasisKind,
        n: usize,
        compute: &dyn Fn() -> Result<FieldSet, PipelineError>,
    ) -> Result<(Arc<FieldSet>, bool), PipelineError> {
        self.fields
            .get(field_key(basis, kind, n), &CancelToken::never(), compute)
    }
}

/// Resets the high-water mark of this process's resident memory (Linux `clear_refs` 5).
fn reset_peak() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// One timed job: the result JSON, per-stage (seconds between stage changes, peak RSS bytes).
/// The job runs without a ground truth, as a user's does; with `evaluation` the final map's
/// mean geodesic errors are measured after it (untimed, `evaluation_s`).
fn timed_job(
    input: &PipelineInput,
    evaluation: Option<&Evaluation>,
    bases: &dyn BasisProvider,
) -> Result<(Value, Value), String> {
    let marks: Mutex<Vec<(Stage, Instant, Option<u64>)>> = Mutex::new(Vec::new());
    let resettable = reset_peak();
    let close = |v: &mut Vec<(Stage, Instant, Option<u64>)>| {
        if let Some(last) = v.last_mut() {
            last.2 = peak_rss_bytes();
        }
    };
    let progress = |s: Stage, _f: f64| {
        if let Ok(mut v) = marks.lock()
            && v.last().map(|m| m.0) != Some(s)
        {
            close(&mut v);
            if resettable {
                reset_peak();
            }
            v.push((s, Instant::now(), None));
        }
    };
    let t = Instant::now();
    let result =
        run_job(input, bases, &progress, &CancelToken::never()).map_err(|e| e.to_string())?;
    let total = t.elapsed().as_secs_f64();
    let mut v = marks.into_inner().map_err(|_| "stage marks poisoned")?;
    close(&mut v);
    let end = Instant::now();
    let stages: Vec<Value> = v
        .iter()
        .enumerate()
        .map(|(i, (s, t0, peak))| {
            let t1 = v.get(i + 1).map_or(end, |m| m.1);
            json!({
                "stage": s.as_str(),
                "seconds": (t1 - *t0).as_secs_f64(),
                "peak_rss_bytes": peak,
            })
        })
        .collect();
    let res = serde_json::to_value(&result).map_err(|e| e.to_string())?;
    let (mean_error, mean_error_original, evaluation_s) = match evaluation {
        Some(ev) => {
            let t = Instant::now();
            let (e, e0) = ev.errors(input, &result)?;
            (json!(e), json!(e0), json!(t.elapsed().as_secs_f64()))
        }
        None => (Value::Null, Value::Null, Value::Null),
    };
    Ok((
        res,
        json!({
            "wall_s": total,
            "stages": stages,
            "timings_s": result.timings_s,
            "peak_rss_is_per_stage": resettable,
            "mean_error": mean_error,
            "mean_error_on_original_meshes": mean_error_original,
            "evaluation_s": evaluation_s,
            "multiresolution": result.multiresolution,
        }),
    ))
}

/// Runs `peer` at basis size `k` on the two OFF files `s`, `t`: its JSON (with our wall time
/// and peak RSS added).
fn run_peer(
    args: &Args,
    k: usize,
    dir: &std::path::Path,
    s: &PathBuf,
    t: &PathBuf,
) -> Result<Value, String> {
    let out = dir.join("pyfm.json");
    let rss = dir.join("pyfm.rss");
    let t0 = Instant::now();
    let status = std::process::Command::new("/usr/bin/time")
        .arg("-f")
        .arg("%M")
        .arg("-o")
        .arg(&rss)
        .arg(&args.python)
        .arg(&args.peer)
        .arg(s)
        .arg(t)
        .args(["--k", &k.to_string(), "--zoomout", "--out"])
        .arg(&out)
        // the peer's progress lines go to our stderr: stdout is the JSON object
        .stdout(std::process::Stdio::from(std::io::stderr()))
        .status()
        .map_err(|e| format!("cannot run {}: {e}", args.peer.display()))?;
    let wall = t0.elapsed().as_secs_f64();
    if !status.success() {
        return Err(format!("{} failed: {status}", args.peer.display()));
    }
    let text = std::fs::read_to_string(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", out.display()))?;
    let peak_kb: Option<u64> = std::fs::read_to_string(&rss)
        .ok()
        .and_then(|x| x.lines().last().and_then(|l| l.trim().parse().ok()));
    Ok(json!({
        "script": args.peer.display().to_string(),
        "wall_s": wall,
        "timings_s": v["timings_s"],
        "peak_rss_bytes": peak_kb.map(|k| k * 1024),
    }))
}

/// Mean normalised geodesic error of `points` (one target point per source vertex) against
/// `gt` on `source` -> `target`: the metrics stage's evaluator
/// (`metrics::ground_truth_errors`, its default points and seed), run on its own.
fn map_error(
    source: &Mesh,
    target: &Mesh,
    gt: &GroundTruth,
    points: &[SurfacePoint],
) -> Result<f64, String> {
    use crate::metrics::{GeodesicCache, MetricsOptions, ground_truth_errors};
    let opts = MetricsOptions::default();
    let geo = GeodesicCache::default()
        .get(target, &opts.heat)
        .map_err(|e| e.to_string())?;
    let errors = ground_truth_errors(
        source,
        target,
        &geo,
        gt,
        &[points],
        &opts,
        &CancelToken::never(),
    )
    .map_err(|e| e.to_string())?;
    errors
        .first()
        .map(|e| e.direct.mean)
        .ok_or_else(|| "no error for the final map".to_string())
}

/// `points` on a mesh made by `levels` [`subdivide_midpoint`]s of `coarse`, as points of
/// `coarse` (the same positions: subdivision does not move the surface). Child `4 f + j` of
/// face `f = [a, b, c]` is `[a, ab, ca]`, `[b, bc, ab]`, `[c, ca, bc]`, `[ab, bc, ca]` for
/// j = 0..3.
pub fn to_unsubdivided(points: &[SurfacePoint], levels: usize) -> Vec<SurfacePoint> {
    const CORNERS: [[[f64; 3]; 3]; 4] = [
        [[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.5, 0.0, 0.5]],
        [[0.0, 1.0, 0.0], [0.0, 0.5, 0.5], [0.5, 0.5, 0.0]],
        [[0.0, 0.0, 1.0], [0.5, 0.0, 0.5], [0.0, 0.5, 0.5]],
        [[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]],
    ];
    points
        .iter()
        .map(|p| {
            let (mut face, mut bary) = (p.face, p.bary);
            for _ in 0..levels {
                let child = &CORNERS[(face % 4) as usize];
                let mut up = [0.0; 3];
                for (i, corner) in child.iter().enumerate() {
                    for j in 0..3 {
                        up[j] += bary[i] * corner[j];
                    }
                }
                (face, bary) = (face / 4, up);
            }
            SurfacePoint { face, bary }
        })
        .collect()
}

/// What the bench measures the final map against: the ground truth on the job's meshes and,
/// after subdivision, the identity on the original meshes (their vertices keep their ids).
struct Evaluation {
    ground_truth: GroundTruth,
    original: Option<(Mesh, Mesh)>,
    levels: usize,
}

impl Evaluation {
    /// `(error on the job's meshes, error on the original meshes)` of the job's final map.
    fn errors(
        &self,
        input: &PipelineInput,
        result: &crate::pipeline::MatchResult,
    ) -> Result<(f64, Option<f64>), String> {
        let points = result.map.points();
        if result.target.faces != input.target.n_faces() {
            return Err("validation changed the target's faces: the map is not evaluated".into());
        }
        let on_input = map_error(&input.source, &input.target, &self.ground_truth, &points)?;
        let on_original = match &self.original {
            Some((s0, t0)) => {
                let n0 = s0.n_vertices().min(points.len());
                let coarse = to_unsubdivided(&points[..n0], self.levels);
                Some(map_error(s0, t0, &GroundTruth::Identity, &coarse)?)
            }
            None => None,
        };
        Ok((on_input, on_original))
    }
}

/// The identity ground truth of two meshes with the same vertices after `subdivisions`
/// midpoint subdivisions of each (module doc): all vertices when the faces were the same (or
/// nothing was subdivided), else the original vertices only (they keep their ids, first).
pub fn identity_after_subdivision(
    source: &Mesh,
    target: &Mesh,
    subdivisions: usize,
) -> GroundTruth {
    if subdivisions == 0 || source.faces == target.faces {
        return GroundTruth::Identity;
    }
    let ids: Vec<u32> = (0..source.n_vertices().min(target.n_vertices()) as u32).collect();
    GroundTruth::Pairs {
        source: ids.clone(),
        target: ids,
        target_sym: None,
    }
}

pub fn run(args: Args) -> CliResult {
    let mut meshes = Vec::new();
    for p in [&args.source, &args.target] {
        let mut m = load_mesh(p, None)?.mesh;
        for _ in 0..args.subdivide {
            m = subdivide_midpoint(&m);
        }
        meshes.push(m);
    }
    let tgt = meshes.pop().ok_or("no target")?;
    let src = meshes.pop().ok_or("no source")?;
    let evaluation = if args.identity {
        let s0 = load_mesh(&args.source, None)?.mesh;
        let t0 = load_mesh(&args.target, None)?.mesh;
        let ground_truth = identity_after_subdivision(&s0, &t0, args.subdivide);
        let same_count = s0.n_vertices() == t0.n_vertices();
        Some(Evaluation {
            ground_truth,
            original: (args.subdivide > 0 && same_count).then_some((s0, t0)),
            levels: args.subdivide,
        })
    } else {
        None
    };
    let dir = match &args.work_dir {
        Some(d) => d.clone(),
        None => {
            std::env::temp_dir().join(format!("flowmatch-bench-pipeline-{}", std::process::id()))
        }
    };
    std::fs::create_dir_all(&dir)?;
    let (sp, tp) = (dir.join("source.off"), dir.join("target.off"));
    if !args.no_peer {
        write_mesh(&sp, &src, Some(MeshFormat::Off))?;
        write_mesh(&tp, &tgt, Some(MeshFormat::Off))?;
    }
    let base_options = PipelineOptions {
        k: args.k,
        fields: args.fields,
        ..Default::default()
    };
    let input = PipelineInput {
        source: Arc::new(src),
        target: Arc::new(tgt),
        initial_map: None,
        functional_map: None,
        y_basis: None,
        model: None,
        ground_truth: None,
        options: match &args.options {
            Some(o) => crate::cli::matching::merge_options(&base_options, o)?,
            None => base_options,
        },
    };
    let kept = Kept {
        bases: Mutex::new(HashMap::new()),
        fields: FieldCache::new(u64::MAX),
    };
    let (res, cold) = timed_job(&input, evaluation.as_ref(), &kept)?;
    if let Some(p) = &args.out {
        std::fs::write(p, serde_json::to_vec(&res)?)?;
    }
    let cached = if args.cached {
        Some(timed_job(&input, evaluation.as_ref(), &kept)?.1)
    } else {
        None
    };
    let peer = if args.no_peer {
        None
    } else {
        Some(run_peer(&args, input.options.k, &dir, &sp, &tp)?)
    };
    let ratio = |ours: &Value| {
        peer.as_ref()
            .and_then(|p| Some(ours["wall_s"].as_f64()? / p["wall_s"].as_f64()?))
    };
    let out = json!({
        "source": args.source.display().to_string(),
        "target": args.target.display().to_string(),
        "subdivide": args.subdivide,
        "vertices": [input.source.n_vertices(), input.target.n_vertices()],
        "error_on": match evaluation.as_ref().map(|e| &e.ground_truth) {
            Some(GroundTruth::Pairs { source, .. }) => format!("{} original vertices", source.len()),
            Some(_) => "all vertices".to_string(),
            None => "no ground truth".to_string(),
        },
        "k": input.options.k,
        "fields": input.options.fields,
        "options": serde_json::to_value(&input.options)?,
        "threads": rayon::current_num_threads(),
        "cold": cold,
        "cached": cached,
        "pyfm": peer,
        "ratio_cold_over_pyfm": ratio(&cold),
        "ratio_cached_over_pyfm": cached.as_ref().and_then(ratio),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate::rectangle;

    /// The rectangle with the diagonal of its first quad flipped: same vertices, other faces.
    fn flipped_diagonal(m: &Mesh) -> Mesh {
        let mut f = m.faces.clone();
        let (a, b) = (f[0], f[1]);
        let shared: Vec<u32> = a.iter().copied().filter(|v| b.contains(v)).collect();
        let (pa, pb) = (
            a.iter().copied().find(|v| !shared.contains(v)),
            b.iter().copied().find(|v| !shared.contains(v)),
        );
        let (Some(pa), Some(pb)) = (pa, pb) else {
            panic!("faces 0 and 1 of the rectangle do not share an edge");
        };
        f[0] = [pa, shared[0], pb];
        f[1] = [pb, shared[1], pa];
        Mesh::new(m.vertices.clone(), f)
    }

    #[test]
    fn subdivided_identity_keeps_only_the_original_vertices_when_faces_differ() {
        let m = rectangle(1.0, 1.0, 3, 3);
        let other = flipped_diagonal(&m);
        assert_ne!(m.faces, other.faces);
        assert_eq!(identity_after_subdivision(&m, &m, 1), GroundTruth::Identity);
        assert_eq!(
            identity_after_subdivision(&m, &other, 0),
            GroundTruth::Identity
        );
        let GroundTruth::Pairs { source, target, .. } = identity_after_subdivision(&m, &other, 1)
        else {
            panic!("expected pairs");
        };
        assert_eq!(source, (0..m.n_vertices() as u32).collect::<Vec<_>>());
        assert_eq!(source, target);
        // The fact behind it: the midpoint of the flipped diagonal gets a different position.
        let (s1, t1) = (subdivide_midpoint(&m), subdivide_midpoint(&other));
        let differ = (m.n_vertices()..s1.n_vertices())
            .filter(|&i| s1.vertices[i] != t1.vertices[i])
            .count();
        assert!(differ > 0);
    }

    #[test]
    fn points_of_a_twice_subdivided_mesh_keep_their_positions_on_the_original() {
        let m = rectangle(2.0, 1.0, 3, 2);
        let fine = subdivide_midpoint(&subdivide_midpoint(&m));
        let mut rng = crate::linalg::rng::Rng::new(7);
        let points: Vec<SurfacePoint> = (0..200)
            .map(|_| {
                let face = rng.below(fine.n_faces()) as u32;
                let (u, v) = (rng.uniform(), rng.uniform());
                let (u, v) = if u + v > 1.0 {
                    (1.0 - u, 1.0 - v)
                } else {
                    (u, v)
                };
                SurfacePoint {
                    face,
                    bary: [1.0 - u - v, u, v],
                }
            })
            .collect();
        let coarse = to_unsubdivided(&points, 2);
        for (p, q) in points.iter().zip(&coarse) {
            let (a, b) = (p.position(&fine), q.position(&m));
            assert!(
                (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12),
                "{a:?} != {b:?}"
            );
            assert!(
                q.bary.iter().all(|&w| w >= -1e-12)
                    && (q.bary.iter().sum::<f64>() - 1.0).abs() < 1e-12
            );
        }
        // a vertex of the original mesh stays that vertex
        let v = fine.faces[0][0];
        let corner = to_unsubdivided(
            &[SurfacePoint {
                face: 0,
                bary: [1.0, 0.0, 0.0],
            }],
            2,
        );
        assert_eq!(m.faces[corner[0].face as usize][0], v);
        assert_eq!(corner[0].bary, [1.0, 0.0, 0.0]);
    }
}
