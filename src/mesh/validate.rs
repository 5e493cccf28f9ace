//! Validation and cleaning of input meshes (DESIGN.md §2.1), returning a [`ValidationReport`].
//!
//! Steps, in order (vertex and face ids in errors and warnings are always the *input* ids):
//! 1. at least one face ([`ValidationError::Empty`]);
//! 2. finite coordinates ([`ValidationError::NonFinite`], first vertex);
//! 3. indices in range ([`ValidationError::IndexOutOfRange`], first face);
//! 4. degenerate faces — a repeated vertex, or `2 * area <= degenerate_area_rel * l_max^2`
//!    (an altitude below `degenerate_area_rel` times the longest edge: scale-invariant, per face) —
//!    are **removed with a warning** by default ([`DegeneratePolicy::Remove`]): their cotangent
//!    weights are infinite, and repeated-vertex "triangles" are not triangles. Removing a
//!    zero-area face inside a surface opens a hole, which the report's boundary loops then show.
//!    [`DegeneratePolicy::Refuse`] refuses instead;
//! 5. duplicate faces (the same vertex set, in either orientation) are removed, keeping the
//!    first, with a warning;
//! 6. edge-manifold: an edge in more than two faces is refused ([`ValidationError::NonManifoldEdge`]);
//! 7. consistent orientation: two faces traversing a shared edge in the same direction are refused
//!    ([`ValidationError::InconsistentOrientation`]; a non-orientable surface always has one).
//!    Flowmatch does not re-orient: CCW seen from outside is a convention of the input (DESIGN §1).
//!    "First" edge in 6 and 7 means smallest `(min id, max id)`;
//! 8. vertex-manifold: a vertex whose faces form several fans (a "bow-tie", two sheets touching
//!    at one vertex) is **kept with a warning** by default ([`VertexPolicy::Keep`]): the cotangent
//!    Laplacian is well defined there, and splitting it would change the vertex ids that ground
//!    truth and user maps refer to (the SCAPE meshes have one). Topology below is computed on the
//!    surface with such vertices split (one copy per fan), which is what the genus means.
//!    [`VertexPolicy::Refuse`] refuses ([`ValidationError::NonManifoldVertex`]);
//! 9. connected components (faces connected through shared edges): by default the **largest by
//!    area is kept** and the others dropped, with a warning ([`ComponentPolicy::KeepLargest`]);
//!    [`ComponentPolicy::KeepAll`] keeps them, [`ComponentPolicy::Refuse`] refuses;
//! 10. unreferenced vertices (in the input, or only used by removed faces) are removed;
//!     `old_to_new` / `new_to_old` map between input and cleaned ids.
//!
//! Report: counts, edges, boundary edges and loops, Euler characteristic `V - E + F` of the
//! cleaned mesh, genus `sum_c (2 - chi_c - b_c) / 2` over components `c` of the fan-split
//! surface, area, bounding box, mean edge length.

mod analyze;

use super::{Mesh, norm, sub};
use analyze::analyze;
use serde::Serialize;
use std::collections::HashSet;

/// What to do with degenerate faces.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize)]
pub enum DegeneratePolicy {
    /// Remove them with a warning (default).
    #[default]
    Remove,
    /// Refuse the mesh with [`ValidationError::DegenerateFace`].
    Refuse,
}

/// What to do with non-manifold ("bow-tie") vertices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize)]
pub enum VertexPolicy {
    /// Keep them with a warning (default).
    #[default]
    Keep,
    /// Refuse the mesh with [`ValidationError::NonManifoldVertex`].
    Refuse,
}

/// What to do with several connected components.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize)]
pub enum ComponentPolicy {
    /// Keep the component of largest area, drop the others with a warning (default).
    #[default]
    KeepLargest,
    /// Keep every component (the Laplacian then has one zero eigenvalue per component).
    KeepAll,
    /// Refuse the mesh with [`ValidationError::Disconnected`].
    Refuse,
}

/// Options of [`validate_and_clean`].
#[derive(Clone, Debug)]
pub struct ValidationOptions {
    /// A face is degenerate when `2 * area <= degenerate_area_rel * longest_edge^2`
    /// (or when a vertex repeats).
    pub degenerate_area_rel: f64,
    pub degenerate: DegeneratePolicy,
    pub nonmanifold_vertices: VertexPolicy,
    pub components: ComponentPolicy,
}

impl Default for ValidationOptions {
    fn default() -> Self {
        ValidationOptions {
            degenerate_area_rel: 1e-12,
            degenerate: DegeneratePolicy::Remove,
            nonmanifold_vertices: VertexPolicy::Keep,
            components: ComponentPolicy::KeepLargest,
        }
    }
}

/// What validation found. Serialised as the JSON of `flowmatch mesh-info`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ValidationReport {
    /// Vertices of the cleaned mesh.
    pub vertices: usize,
    /// Faces of the cleaned mesh.
    pub faces: usize,
    /// Unique edges of the cleaned mesh.
    pub edges: usize,
    pub input_vertices: usize,
    pub input_faces: usize,
    /// Input vertices referenced by no input face.
    pub removed_unreferenced_vertices: usize,
    /// All removed vertices (unreferenced, or used only by removed faces).
    pub removed_vertices: usize,
    pub removed_degenerate_faces: usize,
    pub removed_duplicate_faces: usize,
    /// Faces of the dropped components ([`ComponentPolicy::KeepLargest`]).
    pub removed_component_faces: usize,
    /// Components before [`ComponentPolicy`] was applied.
    pub input_components: usize,
    /// Components of the cleaned mesh.
    pub components: usize,
    /// Vertices of the cleaned mesh whose faces form several fans (kept, see [`VertexPolicy`]).
    pub nonmanifold_vertices: usize,
    pub boundary_edges: usize,
    pub boundary_loops: usize,
    /// No boundary edge.
    pub closed: bool,
    /// `V - E + F` of the cleaned mesh.
    pub euler_characteristic: i64,
    /// `sum over components c of (2 - chi_c - b_c) / 2` on the fan-split surface.
    pub genus: i64,
    pub area: f64,
    /// `[min, max]` corners of the axis-aligned bounding box.
    pub bounding_box: [[f64; 3]; 2],
    pub mean_edge_length: f64,
    pub warnings: Vec<String>,
}

/// A validated mesh with its report and the maps between input and cleaned ids.
#[derive(Clone, Debug)]
pub struct CleanMesh {
    pub mesh: Mesh,
    pub report: ValidationReport,
    /// For each input vertex, its cleaned id (`None` when removed). Length `input_vertices`.
    pub old_to_new: Vec<Option<u32>>,
    /// For each cleaned vertex, its input id. Length `vertices`.
    pub new_to_old: Vec<u32>,
    /// For each cleaned face, its input face id (of the triangle as read). Length `faces`.
    pub face_new_to_old: Vec<u32>,
}

/// Why a mesh was refused. Each names the element (input ids) and the reason.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ValidationError {
    #[error("mesh has no faces")]
    Empty,
    #[error("all {faces} faces are degenerate (zero area or a repeated vertex)")]
    AllFacesDegenerate { faces: usize },
    #[error("vertex {vertex} has a non-finite coordinate {axis} = {value}")]
    NonFinite {
        vertex: usize,
        axis: char,
        value: f64,
    },
    #[error(
        "face {face} corner {corner} refers to vertex {index}, out of range (mesh has {n_vertices} vertices)"
    )]
    IndexOutOfRange {
        face: usize,
        corner: usize,
        index: u32,
        n_vertices: usize,
    },
    #[error("face {face} {vertices:?} is degenerate: {reason}")]
    DegenerateFace {
        face: usize,
        vertices: [u32; 3],
        reason: String,
    },
    #[error("edge ({a}, {b}) is non-manifold: shared by {count} faces {faces:?}")]
    NonManifoldEdge {
        a: u32,
        b: u32,
        count: usize,
        faces: Vec<usize>,
    },
    #[error(
        "faces {face_a} and {face_b} are inconsistently oriented: both traverse edge ({a}, {b}) in the same direction"
    )]
    InconsistentOrientation {
        a: u32,
        b: u32,
        face_a: usize,
        face_b: usize,
    },
    #[error(
        "vertex {vertex} is non-manifold: its faces form {fans} separate fans (first faces of each: {faces:?})"
    )]
    NonManifoldVertex {
        vertex: u32,
        fans: usize,
        faces: Vec<usize>,
    },
    #[error(
        "mesh has {components} connected components (faces per component, largest first: {faces:?})"
    )]
    Disconnected {
        components: usize,
        faces: Vec<usize>,
    },
}

impl ValidationError {
    /// A short stable code for the kind of error (used by the service's JSON errors).
    pub fn code(&self) -> &'static str {
        match self {
            ValidationError::Empty => "empty_mesh",
            ValidationError::AllFacesDegenerate { .. } => "all_faces_degenerate",
            ValidationError::NonFinite { .. } => "non_finite",
            ValidationError::IndexOutOfRange { .. } => "index_out_of_range",
            ValidationError::DegenerateFace { .. } => "degenerate_face",
            ValidationError::NonManifoldEdge { .. } => "non_manifold_edge",
            ValidationError::InconsistentOrientation { .. } => "inconsistent_orientation",
            ValidationError::NonManifoldVertex { .. } => "non_manifold_vertex",
            ValidationError::Disconnected { .. } => "disconnected",
        }
    }
}

/// Check and clean `mesh` (see the module documentation for the steps and policies).
pub fn validate_and_clean(
    mesh: &Mesh,
    opts: &ValidationOptions,
) -> Result<CleanMesh, ValidationError> {
    let nv = mesh.n_vertices();
    if mesh.faces.is_empty() {
        return Err(ValidationError::Empty);
    }
    for (i, v) in mesh.vertices.iter().enumerate() {
        for (d, &c) in v.iter().enumerate() {
            if !c.is_finite() {
                return Err(ValidationError::NonFinite {
                    vertex: i,
                    axis: ['x', 'y', 'z'][d],
                    value: c,
                });
            }
        }
    }
    for (f, t) in mesh.faces.iter().enumerate() {
        for (c, &i) in t.iter().enumerate() {
            if i as usize >= nv {
                return Err(ValidationError::IndexOutOfRange {
                    face: f,
                    corner: c,
                    index: i,
                    n_vertices: nv,
                });
            }
        }
    }
    let mut warnings = Vec::new();
    let mut referenced = vec![false; nv];
    for t in &mesh.faces {
        for &i in t {
            referenced[i as usize] = true;
        }
    }
    let removed_unreferenced = referenced.iter().filter(|&&r| !r).count();

    // Degenerate faces.
    let mut kept: Vec<u32> = Vec::with_capacity(mesh.n_faces());
    let mut n_degenerate = 0usize;
    let mut first_degenerate: Option<(usize, String)> = None;
    for (f, t) in mesh.faces.iter().enumerate() {
        let reason = if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            Some("a vertex repeats".to_string())
        } else {
            let [p0, p1, p2] = mesh.face_points(f);
            let lmax = norm(sub(p1, p0))
                .max(norm(sub(p2, p1)))
                .max(norm(sub(p0, p2)));
            let twice_area = norm(mesh.face_normal_scaled(f));
            (twice_area <= opts.degenerate_area_rel * lmax * lmax).then(|| {
                format!(
                    "area {:e} is negligible for its longest edge {lmax:e}",
                    0.5 * twice_area
                )
            })
        };
        match reason {
            None => kept.push(f as u32),
            Some(reason) => {
                if opts.degenerate == DegeneratePolicy::Refuse {
                    return Err(ValidationError::DegenerateFace {
                        face: f,
                        vertices: *t,
                        reason,
                    });
                }
                n_degenerate += 1;
                if first_degenerate.is_none() {
                    first_degenerate = Some((f, reason));
                }
            }
        }
    }
    if let Some((f, reason)) = first_degenerate {
        warnings.push(format!(
            "removed {n_degenerate} degenerate faces (first: face {f}, {reason})"
        ));
    }
    if kept.is_empty() {
        return Err(ValidationError::AllFacesDegenerate {
            faces: mesh.n_faces(),
        });
    }

    // Duplicate faces (same vertex set, either orientation): keep the first.
    let mut seen = HashSet::with_capacity(kept.len());
    let mut first_dup: Option<(u32, [u32; 3])> = None;
    let before = kept.len();
    kept.retain(|&f| {
        let mut k = mesh.faces[f as usize];
        k.sort_unstable();
        let fresh = seen.insert(k);
        if !fresh && first_dup.is_none() {
            first_dup = Some((f, k));
        }
        fresh
    });
    let n_dup = before - kept.len();
    if let Some((f, k)) = first_dup {
        warnings.push(format!(
            "removed {n_dup} duplicate faces (first: face {f} on vertices {k:?})"
        ));
    }

    // Edge checks and connectivity, in input vertex ids.
    let faces_in: Vec<[u32; 3]> = kept.iter().map(|&f| mesh.faces[f as usize]).collect();
    let an = analyze(&faces_in, &mesh.vertices, &kept)?;
    if let Some((v, fs)) = an.nonmanifold.first()
        && opts.nonmanifold_vertices == VertexPolicy::Refuse
    {
        return Err(ValidationError::NonManifoldVertex {
            vertex: *v,
            fans: fs.len(),
            faces: fs.clone(),
        });
    }

    // Components.
    let input_components = an.n_comp;
    let mut removed_component_faces = 0usize;
    let mut keep_comp = vec![true; an.n_comp];
    if an.n_comp > 1 {
        let mut comp_area = vec![0.0f64; an.n_comp];
        let mut comp_faces = vec![0usize; an.n_comp];
        for (i, &f) in kept.iter().enumerate() {
            let c = an.face_comp[i] as usize;
            comp_area[c] += 0.5 * norm(mesh.face_normal_scaled(f as usize));
            comp_faces[c] += 1;
        }
        // Largest area first; ties to the component of the lowest face id (numbering order).
        let mut order: Vec<usize> = (0..an.n_comp).collect();
        order.sort_by(|&a, &b| comp_area[b].total_cmp(&comp_area[a]).then(a.cmp(&b)));
        match opts.components {
            ComponentPolicy::Refuse => {
                return Err(ValidationError::Disconnected {
                    components: an.n_comp,
                    faces: order.iter().map(|&c| comp_faces[c]).collect(),
                });
            }
            ComponentPolicy::KeepAll => warnings.push(format!(
                "mesh has {} connected components (all kept)",
                an.n_comp
            )),
            ComponentPolicy::KeepLargest => {
                let best = order[0];
                keep_comp = (0..an.n_comp).map(|c| c == best).collect();
                removed_component_faces = kept.len() - comp_faces[best];
                warnings.push(format!(
                    "mesh has {} connected components: kept the largest ({} faces, area {:.6e}), dropped {} faces of the others",
                    an.n_comp, comp_faces[best], comp_area[best], removed_component_faces
                ));
            }
        }
    }
    let kept: Vec<u32> = kept
        .iter()
        .enumerate()
        .filter(|(i, _)| keep_comp[an.face_comp[*i] as usize])
        .map(|(_, &f)| f)
        .collect();

    // Unreferenced vertices.
    let mut used = vec![false; nv];
    for &f in &kept {
        for &i in &mesh.faces[f as usize] {
            used[i as usize] = true;
        }
    }
    let mut old_to_new = vec![None; nv];
    let mut new_to_old = Vec::new();
    for (i, &u) in used.iter().enumerate() {
        if u {
            old_to_new[i] = Some(new_to_old.len() as u32);
            new_to_old.push(i as u32);
        }
    }
    let removed_vertices = nv - new_to_old.len();
    if removed_unreferenced > 0 {
        warnings.push(format!(
            "removed {removed_unreferenced} unreferenced vertices (first: vertex {})",
            referenced.iter().position(|&r| !r).unwrap_or(0)
        ));
    }
    let vertices: Vec<[f64; 3]> = new_to_old
        .iter()
        .map(|&i| mesh.vertices[i as usize])
        .collect();
    let faces: Vec<[u32; 3]> = kept
        .iter()
        .map(|&f| mesh.faces[f as usize].map(|i| old_to_new[i as usize].unwrap_or(0)))
        .collect();
    let clean = Mesh::new(vertices, faces);

    // Topology of the cleaned mesh. Unless components were dropped, the faces are those just
    // analysed with vertex ids relabelled monotonically, which changes none of the counts.
    // (Re-analysis cannot fail: a subset of checked faces.)
    let (fin, nm_first) = if removed_component_faces == 0 {
        let first = an.nonmanifold.first().map(|(v, fs)| (*v, fs.len()));
        (an, first)
    } else {
        let fin = analyze(&clean.faces, &clean.vertices, &kept)?;
        let first = fin
            .nonmanifold
            .first()
            .map(|(v, fs)| (new_to_old[*v as usize], fs.len()));
        (fin, first)
    };
    if let Some((v, fans)) = nm_first {
        warnings.push(format!(
            "{} non-manifold vertices kept (first: input vertex {v}, {fans} fans)",
            fin.nonmanifold.len(),
        ));
    }
    let mut genus = 0i64;
    for c in 0..fin.n_comp {
        let faces_c = fin.face_comp.iter().filter(|&&x| x as usize == c).count() as i64;
        let chi_c = fin.comp_fans[c] - fin.comp_edges[c] + faces_c;
        genus += (2 - chi_c - fin.comp_loops[c]) / 2;
    }
    let chi = clean.n_vertices() as i64 - fin.edges as i64 + clean.n_faces() as i64;
    let (lo, hi) = clean.bounding_box().unwrap_or(([0.0; 3], [0.0; 3]));
    let mean_edge_length = fin.edge_length_sum / fin.edges as f64;
    let report = ValidationReport {
        vertices: clean.n_vertices(),
        faces: clean.n_faces(),
        edges: fin.edges,
        input_vertices: nv,
        input_faces: mesh.n_faces(),
        removed_unreferenced_vertices: removed_unreferenced,
        removed_vertices,
        removed_degenerate_faces: n_degenerate,
        removed_duplicate_faces: n_dup,
        removed_component_faces,
        input_components,
        components: fin.n_comp,
        nonmanifold_vertices: fin.nonmanifold.len(),
        boundary_edges: fin.boundary_edges,
        boundary_loops: fin.comp_loops.iter().sum::<i64>() as usize,
        closed: fin.boundary_edges == 0,
        euler_characteristic: chi,
        genus,
        area: clean.area(),
        bounding_box: [lo, hi],
        mean_edge_length,
        warnings,
    };
    Ok(CleanMesh {
        mesh: clean,
        report,
        old_to_new,
        new_to_old,
        face_new_to_old: kept,
    })
}

#[cfg(test)]
mod tests;
