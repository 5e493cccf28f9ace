//! Blended Intrinsic Maps on meshes with holes (issue 13, item 1).
//!
//! BIM needs closed genus-0 surfaces; scans have holes. [`blended_intrinsic_map_open`] checks
//! the topology of each mesh (pinched vertices split first, as BIM does), refuses genus > 0
//! with an error naming the genus (no fallback: a map that is not continuous would defeat the
//! flow), closes every boundary loop of a copy with a cap ([`crate::mesh::holes`]), runs
//! [`blended_intrinsic_map_guided`] on the closed copies and brings the map back:
//! - source: real vertices keep their ids (split copies and cap vertices come after them), so
//!   the map of the real vertices is the first `n` entries; a cap vertex's guide entry is that
//!   of the nearest vertex of its loop;
//! - target: face ids of the real faces are unchanged; an image on a cap face goes to the
//!   nearest point of that cap's boundary loop ([`CappedMesh::to_real`]), on a real face.
//!
//! The user's meshes and ids are untouched; closed meshes go to BIM unchanged. Several
//! connected components are refused here: validation keeps the largest before the pipeline
//! (`ComponentPolicy::KeepLargest`, with a warning).

use super::{
    BimError, BimOptions, BimResult, blended_intrinsic_map_guided, count_flipped_faces,
    split_pinched_vertices,
};
use crate::cancel::CancelToken;
use crate::mesh::holes::{CapOptions, CappedMesh, close_boundary_loops};
use crate::mesh::{Mesh, Topology, norm, sub};
use serde::{Deserialize, Serialize};

/// What was closed on one mesh.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CapInfo {
    pub boundary_loops: usize,
    pub boundary_edges: usize,
    /// Vertices and faces added by the caps.
    pub cap_vertices: usize,
    pub cap_faces: usize,
}

/// Caps of both meshes, and how many images were moved off a target cap.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OpenInfo {
    pub source: CapInfo,
    pub target: CapInfo,
    /// Source vertices whose image fell on a target cap (moved to the cap's boundary loop).
    pub images_moved_off_caps: usize,
}

impl OpenInfo {
    /// Whether any hole was closed.
    pub fn capped(&self) -> bool {
        self.source.boundary_loops + self.target.boundary_loops > 0
    }

    /// A one-line warning for the job's result, when holes were closed.
    pub fn warning(&self) -> Option<String> {
        self.capped().then(|| {
            format!(
                "Blended Intrinsic Maps ran on closed copies: {} boundary loop(s) ({} edges) of \
                 the source and {} ({} edges) of the target were capped; {} image(s) in a \
                 target cap were moved to the nearest point of its boundary",
                self.source.boundary_loops,
                self.source.boundary_edges,
                self.target.boundary_loops,
                self.target.boundary_edges,
                self.images_moved_off_caps
            )
        })
    }
}

/// A closed copy of `mesh` (pinched vertices split, then holes capped), after checking that
/// it is connected and of genus 0.
fn closed_copy(mesh: &Mesh, which: &'static str) -> Result<(CappedMesh, CapInfo), BimError> {
    let err = |reason: String| BimError::NotGenusZero {
        mesh: which,
        reason,
    };
    let topo = Topology::new(mesh);
    let (split, _) = split_pinched_vertices(mesh, &topo);
    let topo = Topology::new(&split);
    let components = face_components(&split, &topo);
    if components > 1 {
        return Err(err(format!(
            "{components} connected components (keep the largest when validating)"
        )));
    }
    let loops = crate::mesh::holes::boundary_loops(&split, &topo);
    let chi = split.n_vertices() as i64 - topo.n_edges() as i64 + split.n_faces() as i64;
    let genus2 = 2 - chi - loops.len() as i64;
    if genus2 != 0 {
        return Err(err(format!(
            "genus {} (Euler characteristic {chi}, {} boundary loops); Blended Intrinsic Maps \
             needs genus 0: give an initial map",
            genus2 as f64 / 2.0,
            loops.len()
        )));
    }
    let capped = close_boundary_loops(&split, &CapOptions::default());
    let info = CapInfo {
        boundary_loops: capped.loops.len(),
        boundary_edges: capped.loops.iter().map(|l| l.vertices.len()).sum(),
        cap_vertices: capped.cap_vertices(),
        cap_faces: capped.mesh.n_faces() - capped.real_faces,
    };
    Ok((capped, info))
}

/// Connected components through edges.
fn face_components(mesh: &Mesh, topo: &Topology) -> usize {
    let mut seen = vec![false; mesh.n_faces()];
    let mut n = 0;
    for s in 0..mesh.n_faces() {
        if seen[s] {
            continue;
        }
        n += 1;
        seen[s] = true;
        let mut stack = vec![s];
        while let Some(f) = stack.pop() {
            for c in 0..3 {
                if let Some(g) = topo.neighbour(f, c)
                    && !seen[g as usize]
                {
                    seen[g as usize] = true;
                    stack.push(g as usize);
                }
            }
        }
    }
    n
}

/// [`blended_intrinsic_map_guided`] for meshes that may have holes (module doc). `guides` (one
/// target vertex per source vertex each) refer to the real meshes. The result's map has one
/// point per source vertex, on real target faces; `info.flipped_faces` is recounted on the real
/// meshes.
pub fn blended_intrinsic_map_open(
    source: &Mesh,
    target: &Mesh,
    opts: &BimOptions,
    guides: &[&[u32]],
    cancel: &CancelToken,
) -> Result<(BimResult, OpenInfo), BimError> {
    let (cs, info_s) = closed_copy(source, "source")?;
    let (ct, info_t) = closed_copy(target, "target")?;
    let mut info = OpenInfo {
        source: info_s,
        target: info_t,
        images_moved_off_caps: 0,
    };
    if !info.capped() {
        let r = blended_intrinsic_map_guided(source, target, opts, guides, cancel)?;
        return Ok((r, info));
    }
    let n = source.n_vertices();
    let mut guides_ext: Vec<Vec<u32>> = Vec::with_capacity(guides.len());
    for (i, g) in guides.iter().enumerate() {
        if g.len() != n {
            return Err(BimError::InvalidGuide(format!(
                "guide {i}: {} entries for a source of {n} vertices",
                g.len()
            )));
        }
        guides_ext.push(extend_guide(&cs, g, n));
    }
    let refs: Vec<&[u32]> = guides_ext.iter().map(|g| &g[..]).collect();
    let mut r = blended_intrinsic_map_guided(&cs.mesh, &ct.mesh, opts, &refs, cancel)?;
    let back = |m: Vec<crate::mesh::SurfacePoint>, moved: &mut usize| {
        m.into_iter()
            .take(n)
            .map(|p| {
                if ct.is_cap_face(p.face) {
                    *moved += 1;
                }
                ct.to_real(p)
            })
            .collect::<Vec<_>>()
    };
    let mut moved = 0;
    r.map = back(std::mem::take(&mut r.map), &mut moved);
    info.images_moved_off_caps = moved;
    let mut ignore = 0;
    r.group_maps = std::mem::take(&mut r.group_maps)
        .into_iter()
        .map(|m| back(m, &mut ignore))
        .collect();
    for alt in &mut r.alternatives {
        alt.map = back(std::mem::take(&mut alt.map), &mut ignore);
    }
    r.info.flipped_faces = count_flipped_faces(source, target, &r.map);
    Ok((r, info))
}

/// The guide on the closed source: real vertices keep theirs, split copies take their
/// original's (same position, found through the loop-free split: copies are appended in
/// order), cap vertices the entry of the nearest vertex of their loop.
fn extend_guide(cs: &CappedMesh, guide: &[u32], n: usize) -> Vec<u32> {
    let m = &cs.mesh;
    let mut out = guide.to_vec();
    // vertices n..real_vertices are pinched-vertex copies: the original sits at the same place
    for v in n..m.n_vertices() {
        let x = m.vertices[v];
        let best = if v < cs.real_vertices {
            (0..n).min_by(|&a, &b| {
                norm(sub(m.vertices[a], x)).total_cmp(&norm(sub(m.vertices[b], x)))
            })
        } else {
            let lp = cs
                .loops
                .iter()
                .flat_map(|l| l.vertices.iter().map(|&u| u as usize));
            lp.min_by(|&a, &b| norm(sub(m.vertices[a], x)).total_cmp(&norm(sub(m.vertices[b], x))))
        };
        let b = best.unwrap_or(0);
        out.push(out.get(b).copied().unwrap_or(guide[0]));
    }
    out
}

#[cfg(test)]
mod tests;
