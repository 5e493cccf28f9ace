//! The maps of the library's methods on one pair (`nn`, `zoomout`, `flow` with its T0), and
//! external predictions read from files, for `flowmatch eval`.

use crate::cancel::CancelToken;
use crate::fmap::{ZoomOutOptions, pointmap_to_fmap, zoomout};
use crate::mesh::{Mesh, MeshGeometry, SurfacePoint};
use crate::metrics::vertex_map_points;
use crate::pipeline::{BasisProvider, DirectBasis};
use crate::spectral::{EigenOptions, Eigenbasis, SpectralError, compute_eigenbasis};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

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
/// With a learned `model` (`crate::learn::model`, as `match --model`): C is the fit of Eq. (2)
/// with its descriptor options and weights D, and the flow measures its objective on its Y_p;
/// `k` must be the model's k, and `blend` is refused with it.
///
/// The seconds of a method include the bases and C.
pub fn library_maps(
    methods: &[String],
    source: &Mesh,
    target: &Mesh,
    init: Option<&[SurfacePoint]>,
    k: usize,
    blend: Option<(f64, &[u32], &[u32])>,
    model: Option<&crate::learn::model::Model>,
) -> Result<Vec<(String, Vec<SurfacePoint>, f64)>, String> {
    use crate::pipeline::{InitialMap, PipelineInput, PipelineOptions, stages};
    if methods.is_empty() {
        return Ok(Vec::new());
    }
    let never = CancelToken::never();
    let mut rec = stages::Recorder::new(&|_, _| {}, &never);
    let has = |m: &str| methods.iter().any(|x| x == m);
    if let Some(m) = model {
        m.fits(k, None).map_err(|e| format!("model: {e}"))?;
        if blend.is_some() {
            return Err("a model and a ground-truth blend of C are exclusive".into());
        }
    }
    let t = Instant::now();
    let eo = EigenOptions::default();
    let (bn, bm) = rayon::join(
        || compute_eigenbasis(source, k, &eo, &CancelToken::never()),
        || compute_eigenbasis(target, k, &eo, &CancelToken::never()),
    );
    let bn = Arc::new(bn.map_err(|e| format!("source basis: {e}"))?);
    let bm = Arc::new(bm.map_err(|e| format!("target basis: {e}"))?);
    let c = match blend {
        None if model.is_some() => {
            let m = model.ok_or("model: missing")?;
            crate::pipeline::functional_map::supervised_estimate(
                source, &bn, target, &bm, m, &mut rec,
            )
            .map_err(|e| format!("supervised functional map: {e}"))?
            .swap_remove(0)
            .c
        }
        None => stages::descriptor_functional_map(source, &bn, target, &bm, &mut rec)
            .map_err(|e| format!("functional map: {e}"))?,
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
                    stages::nn_baseline(c.as_ref(), &bn, &bm, &mut rec)
                        .map_err(|e| format!("NN map of C (BIM's guide): {e}"))?,
                ),
                Some(_) => None,
            };
            bim = stages::initial_map(
                source,
                &MeshGeometry::new(target),
                None,
                &guide.as_deref().into_iter().collect::<Vec<_>>(),
                stages::T0Alternatives::default(),
                &mut rec,
            )
            .map_err(|e| format!("Blended Intrinsic Maps (T0): {e}"))?
            .points;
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
        y_basis: model.map(|m| m.y_basis_mat()),
        model: None,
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
        let nn = vertex_map_points(target, &r.baseline.nn.vertex).map_err(|e| e.to_string())?;
        out.push(("nn".to_string(), nn, f64::NAN));
    }
    Ok(out)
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
        crate::mesh::generate::ellipsoid(3, [1.2, 0.8, 0.6])
    }

    #[test]
    fn zoomout_method_on_a_self_pair_is_the_identity() {
        // Same mesh on both sides: the descriptor C is diagonal-dominant and ZoomOut refines it
        // to the identity map (up to a few vertices near the symmetric ellipsoid's umbilics).
        let m = ellipsoid();
        let out = library_maps(&["zoomout".to_string()], &m, &m, None, 20, None, None).unwrap();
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
    fn a_model_gives_the_shared_c_and_must_fit_k() {
        let m = crate::mesh::generate::icosphere(1);
        let model = crate::learn::model::example_model(); // k = 6
        let zoom = ["zoomout".to_string()];
        let e = library_maps(&zoom, &m, &m, None, 20, None, Some(&model)).unwrap_err();
        assert!(e.contains("k = 6") && e.contains("k = 20"), "{e}");
        let gt: Vec<u32> = (0..m.n_vertices() as u32).collect();
        let blend = Some((0.5, gt.as_slice(), gt.as_slice()));
        let e = library_maps(&zoom, &m, &m, None, 6, blend, Some(&model)).unwrap_err();
        assert!(e.contains("exclusive"), "{e}");
        // With the model's k: the NN map of the supervised C (the model's 12 descriptor columns).
        let nn = ["nn".to_string()];
        let init = vertex_map_points(&m, &gt).unwrap();
        let out = library_maps(&nn, &m, &m, Some(&init), 6, None, Some(&model)).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].1.len(), m.n_vertices());
    }
}
