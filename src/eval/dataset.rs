//! Benchmark datasets: where a set's meshes and ground truth live, and ground truth rewritten
//! for cleaned meshes (`flowmatch eval`, `flowmatch match --ground-truth-vts`).
//!
//! Layouts (the data folder is an argument, e.g. `../shared/data/scape`):
//! - SCAPE: `DATASET/Meshes/NAME.off`, ground truth the identity on vertex ids;
//! - TOSCA-5k / FAUST-5k: `DATASET/vtx_5k/NAME.off`, ground truth `vtx_5k/corres/NAME.vts`
//!   (**1-based**, line j of A.vts and B.vts are the same point) and `NAME.sym.vts` when present.

use crate::correspondence::GroundTruth;
use crate::formats::vts::read_indices;
use crate::mesh::Mesh;
use crate::mesh::validate::CleanMesh;
use std::path::{Path, PathBuf};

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

/// Dense vertex maps `(T_gt, S o T_gt)` (one target vertex per source vertex) from a ground
/// truth with a symmetric part ([`dense_ground_truth`]).
pub fn dense_gt_and_symmetric(
    gt: &GroundTruth,
    source: &Mesh,
) -> Result<(Vec<u32>, Vec<u32>), String> {
    let GroundTruth::Pairs {
        target_sym: Some(_),
        ..
    } = gt
    else {
        return Err("--fmap-blend needs a ground truth with a symmetric part (.sym.vts)".into());
    };
    let (t, sym) = dense_ground_truth(gt, source)?;
    Ok((t, sym.unwrap_or_default()))
}

/// The dense vertex map `T_gt` (one target vertex per source vertex) of a ground truth, and
/// `S o T_gt` when it has a symmetric part: a source vertex without a pair takes the pair of
/// the nearest (Euclidean) source vertex that has one (the first pair of a repeated vertex).
/// An identity is `0..n`.
pub fn dense_ground_truth(
    gt: &GroundTruth,
    source: &Mesh,
) -> Result<(Vec<u32>, Option<Vec<u32>>), String> {
    let n = source.n_vertices();
    let (s, t, sym) = match gt {
        GroundTruth::Identity => return Ok(((0..n as u32).collect(), None)),
        GroundTruth::VertexMap(m) if m.len() == n => return Ok((m.clone(), None)),
        GroundTruth::VertexMap(m) => {
            return Err(format!(
                "the ground-truth map has {} entries for {n} source vertices",
                m.len()
            ));
        }
        GroundTruth::Pairs {
            source,
            target,
            target_sym,
        } => (source, target, target_sym),
    };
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
    let pick = |x: &[u32]| -> Result<Vec<u32>, String> {
        filled
            .iter()
            .map(|&j| {
                x.get(j)
                    .copied()
                    .ok_or_else(|| format!("ground-truth pair {j} has no target entry"))
            })
            .collect()
    };
    Ok((pick(t)?, sym.as_deref().map(pick).transpose()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ellipsoid() -> Mesh {
        crate::mesh::generate::ellipsoid(3, [1.2, 0.8, 0.6])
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
