//! `flowmatch fmap SOURCE TARGET [--k 150] [--out-dir DIR] [--zoomout]
//! [--source-basis DIR --target-basis DIR]`: descriptor-based functional map (Eq. 1) and its
//! point maps.
//!
//! Writes into DIR: `C.npy` (k_N x k_M, f64, C order; maps target coefficients to source
//! coefficients, DESIGN.md §1), `map_nn.txt` (one 0-based target vertex per source vertex, one
//! per line), and with `--zoomout` also `C_zoomout.npy` and `map_zoomout.txt`. Prints a JSON
//! summary with per-stage timings. Vertex ids are those of the validated meshes (identical to
//! the file's when validation removed nothing; a warning says otherwise).
//!
//! Basis directories are those written by `flowmatch basis` (`evals.npy`, `evecs.npy`,
//! `mass.npy`); without them the bases are computed.

use super::CliResult;
use crate::cancel::CancelToken;
use crate::fmap::{
    FmapOptions, OrientedZoomOutOptions, ZoomOutOptions, both_descriptors, estimate, nn_vertex_map,
    oriented_zoomout, project, zoomout,
};
use crate::formats::npy::{read_npy, read_npy_mat, write_npy_mat};
use crate::mesh::Mesh;
use crate::mesh::io::{MeshFormat, load_mesh};
use crate::spectral::{EigenOptions, Eigenbasis, EigenbasisKey, compute_eigenbasis};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Which saliency kernel computes the descriptors (`DescriptorOptions::fast_saliency`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SaliencyKernel {
    Fast,
    Reference,
}

impl SaliencyKernel {
    /// The value of `DescriptorOptions::fast_saliency`; `--fast-saliency` forces `fast`.
    pub fn is_fast(self, fast_flag: bool) -> bool {
        fast_flag || self == SaliencyKernel::Fast
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Source mesh N (the map goes source -> target).
    pub source: PathBuf,
    /// Target mesh M.
    pub target: PathBuf,
    /// Basis size on both meshes (C is k x k).
    #[arg(long, default_value_t = 150)]
    pub k: usize,
    /// Output directory (created if missing).
    #[arg(long, default_value = ".")]
    pub out_dir: PathBuf,
    /// Also refine with ZoomOut (k0 -> k).
    #[arg(long)]
    pub zoomout: bool,
    /// ZoomOut initial size k0.
    #[arg(long, default_value_t = ZoomOutOptions::default().k0)]
    pub zo_k0: usize,
    /// ZoomOut starts from a separate fit at this size (same descriptors, fitted at
    /// zo_fit_k x zo_fit_k, capped at k) instead of the leading block of the k x k C; 0 = the
    /// leading block. Default 30: on the first 10 SCAPE pairs the ZoomOut mean error was 0.0605
    /// from a 30 x 30 fit vs 0.0747 from the 30 x 30 block of the 150 x 150 fit.
    #[arg(long, default_value_t = 30)]
    pub zo_fit_k: usize,
    /// ZoomOut step.
    #[arg(long, default_value_t = ZoomOutOptions::default().step)]
    pub zo_step: usize,
    /// Fit C at k_fit x k_fit (default: --k); NN from that C, ZoomOut from it up to --k.
    #[arg(long)]
    pub k_fit: Option<usize>,
    /// Per-family descriptor weights (hks,wks,curvature,log_curvature,saliency), multiplying
    /// every column of the family (the diagonal D of Eq. 2); default all 1.
    #[arg(long, value_delimiter = ',')]
    pub family_weights: Option<Vec<f64>>,
    /// Saliency kernel: `fast` (default, descriptors::saliency::saliency) or `reference`
    /// (saliency_reference: same values to ~1e-12, ~10x slower descriptors).
    #[arg(long, value_enum, default_value_t = SaliencyKernel::Fast)]
    pub saliency_kernel: SaliencyKernel,
    /// Obsolete (the fast kernel is the default); accepted for old command lines.
    #[arg(long, hide = true)]
    pub fast_saliency: bool,
    /// Weight of the orientation-preserving term (fmap::orient, pyFM's w_orient) in the ZoomOut
    /// initial fit (--zo-fit-k, at most 60), on the HKS and WKS columns; 0 = off. Default 0.1
    /// (`fmap::OrientedZoomOutOptions`; chosen on TOSCA-5k, docs/results/orient_weight.md).
    #[arg(long, default_value_t = OrientedZoomOutOptions::default().orient_weight)]
    pub orient_weight: f64,
    /// Run ZoomOut on this many farthest-point samples per mesh (`fmap::zoomout_sampled`, as
    /// `flowmatch match` does); the last map is still computed for every vertex. Default: all
    /// vertices.
    #[arg(long)]
    pub zo_samples: Option<usize>,
    /// Commutativity weight alpha of Eq. (1) (eigenvalues divided by the largest one).
    #[arg(long, default_value_t = crate::fmap::EstimateOptions::default().alpha)]
    pub alpha: f64,
    /// A model file from `flowmatch learn`: its descriptor options, alpha and learned weights D
    /// replace the defaults (Eq. 2), and its Y_p is written to `Y_p.npy`; `--k` must be the
    /// model's k.
    #[arg(long, conflicts_with_all = ["family_weights", "k_fit"])]
    pub model: Option<PathBuf>,
    /// Basis directory of the source (from `flowmatch basis`).
    #[arg(long, requires = "target_basis")]
    pub source_basis: Option<PathBuf>,
    /// Basis directory of the target.
    #[arg(long, requires = "source_basis")]
    pub target_basis: Option<PathBuf>,
    /// Mesh format, overriding the file extensions (obj, off, ply).
    #[arg(long)]
    pub format: Option<String>,
}

/// Read a basis written by `flowmatch basis`, truncated to `k`, checked against `mesh`.
pub fn read_basis_dir(dir: &Path, mesh: &Mesh, k: usize) -> Result<Eigenbasis, String> {
    let (es, evals) = read_npy(&dir.join("evals.npy")).map_err(|e| e.to_string())?;
    let evecs = read_npy_mat(&dir.join("evecs.npy")).map_err(|e| e.to_string())?;
    let (ms, mass) = read_npy(&dir.join("mass.npy")).map_err(|e| e.to_string())?;
    let n = mesh.n_vertices();
    if es.len() != 1 || ms.len() != 1 {
        return Err(format!(
            "{}: evals.npy and mass.npy must be 1-D (found shapes {es:?}, {ms:?})",
            dir.display()
        ));
    }
    if evecs.nrows() != n || mass.len() != n {
        return Err(format!(
            "{}: basis has {} rows and {} masses but the mesh has {n} vertices",
            dir.display(),
            evecs.nrows(),
            mass.len()
        ));
    }
    if evecs.ncols() != evals.len() {
        return Err(format!(
            "{}: evecs.npy has {} columns but evals.npy {} values",
            dir.display(),
            evecs.ncols(),
            evals.len()
        ));
    }
    if evals.len() < k {
        return Err(format!(
            "{}: basis has k = {} < --k {k}",
            dir.display(),
            evals.len()
        ));
    }
    if let Some(i) = mass.iter().position(|a| !(a.is_finite() && *a > 0.0)) {
        return Err(format!(
            "{}: mass of vertex {i} is not positive",
            dir.display()
        ));
    }
    Ok(Eigenbasis {
        evals: evals[..k].to_vec(),
        evecs: evecs.subcols(0, k).to_owned(),
        mass,
        max_residual: f64::NAN,
        key: EigenbasisKey {
            mesh_hash: mesh.content_hash(),
            k,
            operator: format!("file:{}", dir.display()),
        },
    })
}

fn write_map(path: &Path, map: &[u32]) -> Result<(), String> {
    let mut s = String::with_capacity(8 * map.len());
    for v in map {
        s.push_str(&v.to_string());
        s.push('\n');
    }
    std::fs::File::create(path)
        .and_then(|mut f| f.write_all(s.as_bytes()))
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// Load a mesh; warns when validation changed the vertex ids.
pub(crate) fn load(
    path: &Path,
    format: Option<MeshFormat>,
    warnings: &mut Vec<String>,
) -> Result<Mesh, String> {
    let clean = load_mesh(path, format).map_err(|e| e.to_string())?;
    if clean.report.vertices != clean.report.input_vertices {
        warnings.push(format!(
            "{}: validation removed {} vertices; map ids refer to the cleaned mesh",
            path.display(),
            clean.report.input_vertices - clean.report.vertices
        ));
    }
    warnings.extend(
        clean
            .report
            .warnings
            .iter()
            .map(|w| format!("{}: {w}", path.display())),
    );
    Ok(clean.mesh)
}

/// Read and check a model file (`learn::model`).
pub(crate) fn read_model(path: &Path) -> Result<crate::learn::model::Model, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    crate::learn::model::Model::from_bytes(&bytes).map_err(|e| format!("{}: {e}", path.display()))
}

fn secs(t: Instant) -> serde_json::Value {
    serde_json::json!(t.elapsed().as_secs_f64())
}

pub fn run(args: Args) -> CliResult {
    let t_all = Instant::now();
    if let Some(w) = args.family_weights.as_ref().filter(|w| w.len() != 5) {
        return Err(format!(
            "--family-weights needs 5 comma-separated values (hks,wks,curvature,log_curvature,saliency), got {}",
            w.len()
        )
        .into());
    }
    let format = match &args.format {
        Some(f) => Some(MeshFormat::from_name(f).ok_or(format!("unknown format {f:?}"))?),
        None => None,
    };
    let model = args.model.as_deref().map(read_model).transpose()?;
    if let Some(m) = &model {
        m.fits(args.k, None).map_err(|e| {
            format!(
                "{}: {e}",
                args.model.as_deref().unwrap_or(Path::new("")).display()
            )
        })?;
    }
    let mut warnings = Vec::new();
    let mut timings = serde_json::Map::new();
    let t = Instant::now();
    let source = load(&args.source, format, &mut warnings)?;
    let target = load(&args.target, format, &mut warnings)?;
    timings.insert("load".into(), secs(t));
    for (name, m) in [(&args.source, &source), (&args.target, &target)] {
        if args.k > m.n_vertices() || args.k < 3 {
            return Err(format!(
                "{}: --k {} must be in 3..={} (vertex count)",
                name.display(),
                args.k,
                m.n_vertices()
            )
            .into());
        }
    }
    let t = Instant::now();
    let (bn, bm) = match (&args.source_basis, &args.target_basis) {
        (Some(ds), Some(dt)) => (
            read_basis_dir(ds, &source, args.k)?,
            read_basis_dir(dt, &target, args.k)?,
        ),
        _ => {
            let eo = EigenOptions::default();
            let bn = compute_eigenbasis(&source, args.k, &eo, &CancelToken::never())
                .map_err(|e| format!("{}: {e}", args.source.display()))?;
            let bm = compute_eigenbasis(&target, args.k, &eo, &CancelToken::never())
                .map_err(|e| format!("{}: {e}", args.target.display()))?;
            (bn, bm)
        }
    };
    timings.insert("basis".into(), secs(t));

    let mut opts = FmapOptions::default();
    opts.estimate.alpha = args.alpha;
    opts.descriptors.fast_saliency = args.saliency_kernel.is_fast(args.fast_saliency);
    if let Some(kf) = args.k_fit {
        if kf == 0 || kf > args.k {
            return Err(format!("--k-fit {kf} must be in 1..={}", args.k).into());
        }
        opts.k_source = Some(kf);
        opts.k_target = Some(kf);
    }
    if let Some(w) = &args.family_weights {
        opts.estimate.weights = Some(opts.descriptors.family_column_weights(w));
    }
    if let Some(m) = &model {
        opts.descriptors = m.descriptors.clone();
        opts.estimate.alpha = m.alpha;
        opts.estimate.weights = Some(m.weights.clone());
    }
    let kf = args.k_fit.unwrap_or(args.k);
    let zo_fit_k = args.zo_fit_k.min(args.k);
    let t = Instant::now();
    let (dn, dm) = both_descriptors(
        &source,
        &bn,
        &target,
        &bm,
        &opts.descriptors,
        &CancelToken::never(),
    )?;
    timings.insert("descriptors".into(), secs(t));
    let t = Instant::now();
    let kp = kf.max(zo_fit_k);
    let an = project(&bn, kp, dn.values.as_ref());
    let am = project(&bm, kp, dm.values.as_ref());
    let fit = |k: usize| {
        estimate(
            an.subrows(0, k),
            am.subrows(0, k),
            &bn.evals[..k],
            &bm.evals[..k],
            &opts.estimate,
            &CancelToken::never(),
        )
    };
    let (c, info) = fit(kf)?;
    timings.insert("fit".into(), secs(t));
    let t = Instant::now();
    let map_nn = nn_vertex_map(c.as_ref(), &bn, &bm)?;
    timings.insert("nn_conversion".into(), secs(t));

    std::fs::create_dir_all(&args.out_dir)
        .map_err(|e| format!("cannot create {}: {e}", args.out_dir.display()))?;
    let t = Instant::now();
    write_npy_mat(&args.out_dir.join("C.npy"), c.as_ref())?;
    write_map(&args.out_dir.join("map_nn.txt"), &map_nn)?;
    if let Some(m) = &model {
        // the model's Y_p (k x p), for `match --fmap C.npy --y-basis Y_p.npy`
        write_npy_mat(&args.out_dir.join("Y_p.npy"), m.y_basis_mat().as_ref())?;
    }
    let mut zo_json = serde_json::Value::Null;
    let mut write_s = t.elapsed().as_secs_f64();
    if args.zoomout {
        let zo = ZoomOutOptions {
            k0: args.zo_k0,
            k_final: None,
            step: args.zo_step,
        };
        let t = Instant::now();
        let z = if zo_fit_k > 0 {
            let oz = OrientedZoomOutOptions {
                fit_k: zo_fit_k,
                orient_weight: args.orient_weight,
                zoomout: zo.clone(),
            };
            let samples = args
                .zo_samples
                .map(|count| crate::fmap::ZoomOutSamples::farthest(&source, &target, count));
            oriented_zoomout(
                &source,
                &bn,
                &dn,
                &target,
                &bm,
                &dm,
                &opts.descriptors,
                &opts.estimate,
                &oz,
                samples.as_ref(),
            )?
            .refined
        } else if let Some(count) = args.zo_samples {
            let samples = crate::fmap::ZoomOutSamples::farthest(&source, &target, count);
            crate::fmap::zoomout_sampled(c.as_ref(), &bn, &bm, &samples, &zo)?
        } else {
            zoomout(c.as_ref(), &bn, &bm, &zo)?
        };
        timings.insert("zoomout".into(), secs(t));
        let t = Instant::now();
        write_npy_mat(&args.out_dir.join("C_zoomout.npy"), z.c.as_ref())?;
        write_map(&args.out_dir.join("map_zoomout.txt"), &z.map)?;
        write_s += t.elapsed().as_secs_f64();
        zo_json = serde_json::json!({
            "options": zo, "init_fit_k": zo_fit_k, "orient_weight": args.orient_weight, "samples": args.zo_samples, "iterations": z.iterations, "k_final": [z.c.nrows(), z.c.ncols()],
        });
    }
    timings.insert("write".into(), serde_json::json!(write_s));
    timings.insert(
        "total".into(),
        serde_json::json!(t_all.elapsed().as_secs_f64()),
    );
    let out = serde_json::json!({
        "source": args.source.display().to_string(),
        "target": args.target.display().to_string(),
        "n_source": source.n_vertices(),
        "n_target": target.n_vertices(),
        "k": args.k,
        "basis": if args.source_basis.is_some() { "files" } else { "computed" },
        "fit": info,
        "options": opts,
        "zoomout": zo_json,
        "out_dir": args.out_dir.display().to_string(),
        "timings_s": timings,
        "warnings": warnings,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;

    fn args(v: &[&str]) -> Result<Args, clap::Error> {
        let mut all = vec!["flowmatch", "fmap", "a.off", "b.off"];
        all.extend_from_slice(v);
        Cli::try_parse_from(all).map(|c| match c.command {
            Command::Fmap(a) => a,
            _ => unreachable!(),
        })
    }

    #[test]
    fn family_weights_and_saliency_kernel_parse() {
        let a = args(&["--family-weights", "1,0.5,0,0,2"]).unwrap();
        assert_eq!(a.family_weights, Some(vec![1.0, 0.5, 0.0, 0.0, 2.0]));
        let w = crate::descriptors::DescriptorOptions::default()
            .family_column_weights(a.family_weights.as_ref().unwrap());
        assert_eq!(w.len(), 310);
        assert_eq!((w[0], w[62], w[124], w[309]), (1.0, 0.5, 0.0, 2.0));
        assert!(args(&["--family-weights", "1,2,x,4,5"]).is_err());
        // A wrong count parses but is refused by `run` before any file is read.
        let short = args(&["--family-weights", "1,2"]).unwrap();
        assert!(run(short).unwrap_err().to_string().contains("needs 5"));
        assert!(args(&[]).unwrap().saliency_kernel.is_fast(false));
        let r = args(&["--saliency-kernel", "reference"]).unwrap();
        assert!(!r.saliency_kernel.is_fast(r.fast_saliency));
    }
}
