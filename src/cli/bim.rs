//! `flowmatch bim SOURCE TARGET [--out map.json]`: Blended Intrinsic Maps from SOURCE to TARGET.
//! Writes the map in the `flowmatch match --init` JSON form `{"face", "bary", "vertex"}`
//! (0-based, one entry per source vertex of the cleaned mesh) and prints the run's info as JSON.
//!
//! `--guide` (default `descriptors`) steers the choice among BIM's candidate maps with a rough
//! vertex map, as `flowmatch match` does: `descriptors` computes both eigenbases at `--k`, the
//! descriptor functional map and its nearest-neighbour conversion; a path reads a vertex map
//! (the `match --init` formats; surface points are rounded to their nearest corner); `none`
//! runs plain BIM.

use super::CliResult;
use crate::bim::BimOptions;
use crate::bim::open::blended_intrinsic_map_open;
use crate::cancel::CancelToken;
use crate::eval::{parse_initial_map, remap_initial_map as remap};
use crate::mesh::io::load_mesh;
use crate::pipeline::InitialMap;
use crate::pipeline::MapOutput;
use crate::spectral::{EigenOptions, compute_eigenbasis};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Source mesh N (the map goes from N to M).
    pub source: PathBuf,
    /// Target mesh M.
    pub target: PathBuf,
    /// Where to write the map JSON (stdout summary only when absent).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// BIM options as a JSON object (fields of `BimOptions`; missing fields take defaults).
    #[arg(long)]
    pub options: Option<String>,
    /// Guide map: `descriptors`, `none`, or a vertex-map file (see the module doc).
    #[arg(long, default_value = "descriptors")]
    pub guide: String,
    /// Eigenbasis size for `--guide descriptors` (capped at the smaller mesh's vertex count - 1).
    #[arg(long, default_value_t = 150)]
    pub k: usize,
}

/// A guide read from a map file: one target vertex per source vertex (ids of the cleaned
/// meshes). Surface points go to the corner of largest barycentric weight.
fn guide_from_file(
    path: &std::path::Path,
    src: &crate::mesh::validate::CleanMesh,
    tgt: &crate::mesh::validate::CleanMesh,
) -> Result<Vec<u32>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let name = path.display().to_string();
    let faces_changed = tgt.report.removed_duplicate_faces
        + tgt.report.removed_degenerate_faces
        + tgt.report.removed_component_faces
        > 0;
    let map = remap(
        parse_initial_map(&text, &name)?,
        &src.old_to_new,
        &tgt.old_to_new,
        faces_changed,
    )
    .map_err(|e| format!("{name}: {e}"))?;
    match map {
        InitialMap::Vertex { vertex } => Ok(vertex),
        InitialMap::Points { face, bary } => face
            .iter()
            .zip(&bary)
            .enumerate()
            .map(|(i, (&f, b))| {
                let t = tgt.mesh.faces.get(f as usize).ok_or(format!(
                    "{name}: entry {i}: face {f} out of range ({} faces)",
                    tgt.mesh.n_faces()
                ))?;
                let c = (0..3).fold(0, |c, j| if b[j] > b[c] { j } else { c });
                Ok(t[c])
            })
            .collect(),
    }
}

/// `--options` as [`BimOptions`] (defaults when absent; unknown fields are refused).
pub fn parse_options(options: Option<&str>) -> Result<BimOptions, serde_json::Error> {
    options.map_or_else(|| Ok(BimOptions::default()), serde_json::from_str)
}

/// The guide selected by `--guide` (`descriptors`, `none` or a file; see the module doc).
pub fn guide_map(
    spec: &str,
    k: usize,
    src: &crate::mesh::validate::CleanMesh,
    tgt: &crate::mesh::validate::CleanMesh,
) -> Result<Option<Vec<u32>>, Box<dyn std::error::Error + Send + Sync>> {
    Ok(match spec {
        "none" => None,
        "descriptors" => {
            // Small meshes: at most n - 1 eigenpairs on either mesh.
            let n = src.mesh.n_vertices().min(tgt.mesh.n_vertices());
            let k = k.min(n.saturating_sub(1)).max(1);
            let eo = EigenOptions::default();
            let (bn, bm) = rayon::join(
                || compute_eigenbasis(&src.mesh, k, &eo, &CancelToken::never()),
                || compute_eigenbasis(&tgt.mesh, k, &eo, &CancelToken::never()),
            );
            let (bn, bm) = (bn?, bm?);
            // The pipeline's own chain: descriptor C, then its NN conversion.
            let never = CancelToken::never();
            let mut rec = crate::pipeline::stages::Recorder::new(&|_, _| {}, &never);
            let c = crate::pipeline::stages::descriptor_functional_map(
                &src.mesh, &bn, &tgt.mesh, &bm, &mut rec,
            )?;
            Some(crate::pipeline::stages::nn_baseline(
                c.as_ref(),
                &bn,
                &bm,
                &mut rec,
            )?)
        }
        path => Some(guide_from_file(std::path::Path::new(path), src, tgt)?),
    })
}

/// BIM with the guide selected by `spec`; the guide's time is the first entry of
/// `info.timings_s` (`"guide"`), excluded from the `"total"` entry (BIM's own time).
pub fn guided_bim(
    spec: &str,
    k: usize,
    src: &crate::mesh::validate::CleanMesh,
    tgt: &crate::mesh::validate::CleanMesh,
    opts: &BimOptions,
) -> Result<
    (crate::bim::BimResult, crate::bim::open::OpenInfo),
    Box<dyn std::error::Error + Send + Sync>,
> {
    let t = std::time::Instant::now();
    let guide = guide_map(spec, k, src, tgt)?;
    let guide_s = t.elapsed().as_secs_f64();
    let (mut res, holes) = blended_intrinsic_map_open(
        &src.mesh,
        &tgt.mesh,
        opts,
        &guide.as_deref().into_iter().collect::<Vec<_>>(),
        &CancelToken::never(),
    )?;
    res.info.timings_s.insert(0, ("guide".into(), guide_s));
    Ok((res, holes))
}

pub fn run(args: Args) -> CliResult {
    let opts = parse_options(args.options.as_deref())?;
    let src = load_mesh(&args.source, None)?;
    let tgt = load_mesh(&args.target, None)?;
    let (res, holes) = guided_bim(&args.guide, args.k, &src, &tgt, &opts)?;
    if let Some(out) = &args.out {
        let m = MapOutput::from_points(&tgt.mesh, &res.map);
        std::fs::write(out, serde_json::to_vec(&m)?)?;
        for (g, gm) in res.group_maps.iter().enumerate() {
            let path = out.with_extension(format!("group{g}.json"));
            std::fs::write(
                path,
                serde_json::to_vec(&MapOutput::from_points(&tgt.mesh, gm))?,
            )?;
        }
    }
    let mut info = serde_json::to_value(&res.info)?;
    info["holes"] = serde_json::to_value(&holes)?;
    println!("{}", serde_json::to_string_pretty(&info)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;
    use crate::mesh::io::{MeshFormat, load_mesh_bytes, off::write_off};
    use crate::mesh::validate::ValidationOptions;

    fn clean(m: &crate::mesh::Mesh) -> crate::mesh::validate::CleanMesh {
        load_mesh_bytes(
            &write_off(m),
            MeshFormat::Off,
            "m.off",
            &ValidationOptions::default(),
        )
        .unwrap()
    }

    #[test]
    fn guide_specs_descriptors_none_and_files() {
        // 42 vertices: the default k = 150 is capped at 41.
        let m = clean(&generate::icosphere(1));
        let n = m.mesh.n_vertices();
        let g = guide_map("descriptors", 150, &m, &m).unwrap().unwrap();
        assert_eq!(g.len(), n);
        assert!(g.iter().all(|&t| (t as usize) < n));
        assert!(guide_map("none", 150, &m, &m).unwrap().is_none());
        let dir = tempfile::tempdir().unwrap();
        let ok = dir.path().join("ok.txt");
        let ids: Vec<String> = (0..n).rev().map(|i| i.to_string()).collect();
        std::fs::write(&ok, ids.join("\n")).unwrap();
        let g = guide_map(ok.to_str().unwrap(), 150, &m, &m)
            .unwrap()
            .unwrap();
        assert_eq!(g, (0..n as u32).rev().collect::<Vec<_>>());
        let bad = dir.path().join("bad.txt");
        std::fs::write(&bad, "0\n1\nx\n").unwrap();
        let e = guide_map(bad.to_str().unwrap(), 150, &m, &m)
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.txt:3"), "{e}");
    }
}
