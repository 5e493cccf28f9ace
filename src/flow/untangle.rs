//! Local untangling of a surface map `T : N -> M` (issue 13, item 4): a barrier-type,
//! injectivity-restoring optimisation per source one-ring, on the target surface.
//!
//! A source face is **flipped** by the test of [`crate::metrics::quality::orientation`] (image
//! normal against the sum of the target normals at its corners' images). Its **area ratio**
//! is `h_f = <(P_j - P_i) x (P_k - P_i), n> / (2 S_f)` with `P` the 3-D images, `n` the unit
//! reference normal and `S_f = area_f(N) area(M) / area(N)` (1 for an area-preserving map,
//! negative when flipped).
//!
//! **One vertex step.** For source vertex v with the images of its one-ring neighbours fixed,
//! the images are projected on the plane through `P_v` normal to the mean target normal at v's
//! and its neighbours' images; there each incident face's ratio is *linear* in the position x
//! of v's image (`h_f(x) = alpha_f + beta_f . x`, the fan's areas sum to a constant). The
//! position maximising the smallest ratio,
//! ```text
//! x* = argmax_x min_f h_f(x)      (|x_1|, |x_2| <= 2 max_u |P_u - P_v| keeps it bounded),
//! ```
//! is a 3-variable linear programme, solved exactly by enumerating the vertices of its feasible
//! polyhedron (triples of active constraints). v then moves from x = 0 towards x* only as far as
//! needed: the smallest `s in [0, 1]` with `min_f h_f(s x*) >= margin * t*` (`t* = min_f
//! h_f(x*)`; each `h_f` is linear in s), or all the way when the planar margin is already met
//! but the 3-D test still fails. The point is projected on the target surface (closest point on
//! the target faces around the images of v and its neighbours) and the move is **kept only if**,
//! over v's incident faces, no face collapses that was not collapsed and either fewer faces are
//! flipped, or as many and the smallest ratio grew. A rejected step tries the older smoothing
//! candidates `(1 - a) P_v + a mean_u P_u`, a = 1, 1/2, 1/4, under the same rule. Moving v changes
//! only its incident faces, so **the number of flipped faces never increases**.
//!
//! **Passes.** Gauss-Seidel over the corners of the flipped faces in ascending order, dilated by
//! `min(pass - 1, 2)` source rings from the second pass on (a fold whose centre cannot be fixed
//! alone is widened to its neighbours, which move only when one of their faces is below the
//! margin), until none is flipped, a pass moves nothing, or `passes` is reached.
//!
//! **Regions.** When the passes stall (a crumpled patch: every one-ring kernel is empty), the
//! corners of the flipped faces dilated by `round` rings split into connected regions (at most
//! 2000 vertices); each region's images are replaced by the solution of the mean-value Laplacian
//! (Floater's weights `tan(theta/2) / |x_u - x_v|` of the source, positive, so injective on a
//! convex planar border: Tutte/Floater) with its border images fixed, in R^3 (200 Gauss-Seidel
//! sweeps from the current images), then projected on the target near the region's images. A
//! region is kept only if none more of its faces are flipped and fewer are flipped or collapsed
//! in all; with `light_fills`, a kept region then takes the lightest fill of 5, 20 and 60 sweeps
//! that leaves it no more flipped and bad faces (the full fill of a large crumpled patch of the
//! refinement drags its points across the surface: FAUST tr_reg_088 -> tr_reg_089, up to 0.1
//! sqrt(area); on the flow's map a light fill keeps a displaced patch where it is: SCAPE
//! mesh013 -> mesh038, final error 0.027 -> 0.034). With a reference map
//! ([`untangle_with_reference`]), its points plus the same harmonic
//! blend of the border's offsets from it are tried too, and the better kept; a reference that
//! removes a thousand flips of a crumpled patch but collapses four faces is taken: the earlier
//! rule, no new collapsed face, kept SCAPE mesh032 -> mesh046's refined map 7% flipped. Then the
//! passes resume. At most `rounds` rounds. Vertices away from the folds keep their points bit
//! for bit.

use crate::mesh::{
    Mesh, MeshGeometry, SurfacePoint, Topology, add, closest_on_triangle, cross, dot, norm, scale,
    sub,
};
use crate::metrics::quality::{Orientation, orientation, reference_normal};

/// Parameters of [`untangle`].
#[derive(Clone, Debug, PartialEq)]
pub struct UntangleOptions {
    /// Gauss-Seidel passes over the vertices around flipped faces.
    pub passes: usize,
    /// A vertex moves until its smallest planar area ratio is this fraction of the best one.
    pub margin: f64,
    /// Region re-embeddings after the passes stall (module doc); 0 = none.
    pub rounds: usize,
    /// A kept region takes the lightest fill that unfolds it as well as the full one (module
    /// doc, "Regions"). For a map whose points are each accurate (the refinement's spectral
    /// projection); off for the flow's, whose crumpled patches are displaced as a whole.
    pub light_fills: bool,
}

impl Default for UntangleOptions {
    fn default() -> Self {
        UntangleOptions {
            passes: 20,
            margin: 0.5,
            rounds: 3,
            light_fills: false,
        }
    }
}

/// What one call did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UntangleInfo {
    pub flipped_before: usize,
    pub flipped_after: usize,
    /// Vertex moves accepted (a vertex may move in several passes).
    pub moves: usize,
    pub passes: usize,
    /// Regions re-embedded (and kept).
    pub regions: usize,
}

/// The incident faces of one source vertex: flipped and collapsed counts, smallest ratio.
#[derive(Clone, Copy, Debug)]
struct Ring {
    flipped: usize,
    collapsed: usize,
    min_ratio: f64,
}

impl Ring {
    /// The acceptance rule of the module doc.
    fn improved_by(&self, new: &Ring) -> bool {
        new.collapsed <= self.collapsed
            && (new.flipped < self.flipped
                || (new.flipped == self.flipped && new.min_ratio > self.min_ratio))
    }
}

struct Ctx<'a> {
    source: &'a Mesh,
    src_topo: &'a Topology,
    target: &'a Mesh,
    tgt_topo: &'a Topology,
    normals: &'a [[f64; 3]],
    /// `S_f` of the module doc, per source face.
    ref_area: Vec<f64>,
    /// Source one-ring neighbours.
    nbrs: Vec<Vec<u32>>,
    /// The map a region may fall back to ([`untangle_with_reference`]).
    reference: Option<&'a [SurfacePoint]>,
    /// [`UntangleOptions::light_fills`].
    light_fills: bool,
}

impl<'a> Ctx<'a> {
    fn new(source: &'a MeshGeometry<'a>, target: &'a MeshGeometry<'a>) -> Ctx<'a> {
        let src_topo = source.topology();
        let area = |g: &MeshGeometry<'_>| g.face_areas().iter().sum::<f64>();
        let s = area(target) / area(source).max(f64::MIN_POSITIVE);
        let ref_area = source
            .face_areas()
            .iter()
            .map(|a| (a * s).max(f64::MIN_POSITIVE))
            .collect();
        let mut nbrs: Vec<Vec<u32>> = vec![Vec::new(); source.mesh().n_vertices()];
        for [i, j] in &src_topo.edges {
            nbrs[*i as usize].push(*j);
            nbrs[*j as usize].push(*i);
        }
        Ctx {
            source: source.mesh(),
            src_topo,
            target: target.mesh(),
            tgt_topo: target.topology(),
            normals: target.face_normals(),
            ref_area,
            nbrs,
            reference: None,
            light_fills: false,
        }
    }

    /// Orientation and area ratio of source face `f`.
    fn face(&self, map: &[SurfacePoint], pos: &[[f64; 3]], f: usize) -> (Orientation, f64) {
        let tri = self.source.faces[f];
        let n = reference_normal(tri, map, self.normals);
        let (o, c) = orientation(tri.map(|v| pos[v as usize]), n);
        let l = norm(n);
        let h = if l > 0.0 { dot(c, n) / l } else { 0.0 };
        (o, 0.5 * h / self.ref_area[f])
    }

    fn ring(&self, map: &[SurfacePoint], pos: &[[f64; 3]], v: usize) -> Ring {
        let mut r = Ring {
            flipped: 0,
            collapsed: 0,
            min_ratio: f64::INFINITY,
        };
        for &f in &self.src_topo.vertex_faces[v] {
            let (o, h) = self.face(map, pos, f as usize);
            match o {
                Orientation::Flipped => r.flipped += 1,
                Orientation::Collapsed => r.collapsed += 1,
                Orientation::Fine => {}
            }
            r.min_ratio = r.min_ratio.min(h);
        }
        r
    }

    fn flipped(&self, map: &[SurfacePoint], pos: &[[f64; 3]]) -> Vec<usize> {
        (0..self.source.n_faces())
            .filter(|&f| self.face(map, pos, f).0 == Orientation::Flipped)
            .collect()
    }

    /// The target faces incident to the corners of `faces`, ascending.
    fn expand(&self, faces: impl IntoIterator<Item = u32>) -> Vec<u32> {
        let mut out: Vec<u32> = faces
            .into_iter()
            .flat_map(|f| self.target.faces[f as usize])
            .flat_map(|c| self.tgt_topo.vertex_faces[c as usize].iter().copied())
            .collect();
        out.sort_unstable();
        out.dedup();
        out
    }

    /// Closest point to `x` on the target faces `faces`.
    fn closest(&self, x: [f64; 3], faces: &[u32]) -> Option<SurfacePoint> {
        let mut best: Option<(f64, SurfacePoint)> = None;
        for &g in faces {
            let [a, b, c] = self.target.face_points(g as usize);
            let bary = closest_on_triangle(x, a, b, c);
            let q = add(add(scale(a, bary[0]), scale(b, bary[1])), scale(c, bary[2]));
            let d = norm(sub(q, x));
            if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                best = Some((d, SurfacePoint { face: g, bary }));
            }
        }
        best.map(|b| b.1)
    }

    /// Closest point to `x` on the target faces incident to the corners of `faces`.
    fn project(&self, x: [f64; 3], faces: &[u32]) -> Option<SurfacePoint> {
        self.closest(x, &self.expand(faces.iter().copied()))
    }

    /// The planar max-min step of the module doc for vertex v (a 3-D point, before projection);
    /// `None` when the plane is degenerate or no position raises the smallest ratio.
    fn barrier_step(
        &self,
        map: &[SurfacePoint],
        pos: &[[f64; 3]],
        v: usize,
        flipped: bool,
        margin: f64,
    ) -> Option<[f64; 3]> {
        let n = self.nbrs[v]
            .iter()
            .chain(std::iter::once(&(v as u32)))
            .fold([0.0; 3], |s, &u| {
                add(s, self.normals[map[u as usize].face as usize])
            });
        let ln = norm(n);
        if ln == 0.0 {
            return None;
        }
        let n = scale(n, 1.0 / ln);
        let e1 = {
            let a = if n[0].abs() < 0.9 {
                [1.0, 0.0, 0.0]
            } else {
                [0.0, 1.0, 0.0]
            };
            let t = sub(a, scale(n, dot(a, n)));
            scale(t, 1.0 / norm(t))
        };
        let e2 = cross(n, e1);
        let o = pos[v];
        let plane = |p: [f64; 3]| {
            let d = sub(p, o);
            [dot(d, e1), dot(d, e2)]
        };
        // rows (b0, b1, g, a): b . x - g t + a >= 0
        let mut rows: Vec<[f64; 4]> = Vec::new();
        let mut reach: f64 = 0.0;
        for &f in &self.src_topo.vertex_faces[v] {
            let tri = self.source.faces[f as usize];
            let c = tri.iter().position(|&w| w as usize == v)?;
            let qa = plane(pos[tri[(c + 1) % 3] as usize]);
            let qb = plane(pos[tri[(c + 2) % 3] as usize]);
            reach = reach.max(qa[0].hypot(qa[1])).max(qb[0].hypot(qb[1]));
            // doubled area of (x, qa, qb) = cross2(qa, qb) + cross2(x, qa - qb)
            let d = [qa[0] - qb[0], qa[1] - qb[1]];
            let w = 0.5 / self.ref_area[f as usize];
            rows.push([
                w * d[1],
                -w * d[0],
                1.0,
                w * (qa[0] * qb[1] - qa[1] * qb[0]),
            ]);
        }
        let n_area = rows.len();
        if n_area == 0 || reach == 0.0 {
            return None;
        }
        let r = 2.0 * reach;
        rows.extend([
            [1.0, 0.0, 0.0, r],
            [-1.0, 0.0, 0.0, r],
            [0.0, 1.0, 0.0, r],
            [0.0, -1.0, 0.0, r],
        ]);
        let (xs, ts) = max_min(&rows)?;
        let h = |x: [f64; 2], row: &[f64; 4]| row[0] * x[0] + row[1] * x[1] + row[3];
        let h0: Vec<f64> = rows[..n_area].iter().map(|row| row[3]).collect();
        let cur = h0.iter().copied().fold(f64::INFINITY, f64::min);
        if ts <= cur {
            return None;
        }
        let mut tau = if ts > 0.0 { margin * ts } else { ts };
        if tau <= cur {
            if !flipped {
                return None;
            }
            tau = ts;
        }
        let mut s: f64 = 0.0;
        for (row, &a0) in rows[..n_area].iter().zip(&h0) {
            let a1 = h(xs, row);
            if a0 < tau && a1 > a0 {
                s = s.max((tau - a0) / (a1 - a0));
            }
        }
        let s = s.clamp(0.0, 1.0);
        Some(add(o, add(scale(e1, s * xs[0]), scale(e2, s * xs[1]))))
    }
}

/// `max_x min` of the linear programme `maximise t s.t. b . x - g t + a >= 0` over the rows
/// `(b0, b1, g, a)` (bounded: the caller includes a box), by enumerating the vertices of the
/// feasible set in `(x, t)`. Returns `(x*, t*)`, `None` if no vertex is found.
fn max_min(rows: &[[f64; 4]]) -> Option<([f64; 2], f64)> {
    let mut best: Option<([f64; 2], f64)> = None;
    let m = rows.len();
    for i in 0..m {
        for j in i + 1..m {
            for k in j + 1..m {
                let a = [rows[i], rows[j], rows[k]].map(|r| [r[0], r[1], -r[2]]);
                let rhs = [-rows[i][3], -rows[j][3], -rows[k][3]];
                let det = dot(a[0], cross(a[1], a[2]));
                let scale_ = norm(a[0]) * norm(a[1]) * norm(a[2]);
                if det.abs() <= 1e-12 * scale_ {
                    continue;
                }
                // Cramer's rule on the columns of a
                let col = |c: usize| [a[0][c], a[1][c], a[2][c]];
                let (c0, c1, c2) = (col(0), col(1), col(2));
                let z = [
                    dot(rhs, cross(c1, c2)) / det,
                    dot(c0, cross(rhs, c2)) / det,
                    dot(c0, cross(c1, rhs)) / det,
                ];
                if !z.iter().all(|x| x.is_finite()) {
                    continue;
                }
                if best.is_some_and(|b| z[2] <= b.1) {
                    continue;
                }
                let feasible = rows.iter().all(|r| {
                    let terms = [r[0] * z[0], r[1] * z[1], -r[2] * z[2], r[3]];
                    let sum: f64 = terms.iter().sum();
                    let mag: f64 = terms.iter().map(|t| t.abs()).sum();
                    sum >= -1e-9 * mag
                });
                if feasible {
                    best = Some(([z[0], z[1]], z[2]));
                }
            }
        }
    }
    best
}

/// The source faces whose image is flipped (module doc), ascending.
pub fn flipped_faces(source: &Mesh, target: &Mesh, map: &[SurfacePoint]) -> Vec<usize> {
    let (gs, gt) = (MeshGeometry::new(source), MeshGeometry::new(target));
    let ctx = Ctx::new(&gs, &gt);
    let pos: Vec<[f64; 3]> = map.iter().map(|p| p.position(target)).collect();
    ctx.flipped(map, &pos)
}

/// Untangle `map` in place (module doc). Uses the topology of both meshes, the source's face
/// areas and the target's face normals from their geometries.
pub fn untangle(
    source: &MeshGeometry<'_>,
    target: &MeshGeometry<'_>,
    map: &mut [SurfacePoint],
    opts: &UntangleOptions,
) -> UntangleInfo {
    untangle_with_reference(source, target, map, None, opts)
}

/// [`untangle`], where a region may also fall back to the points of `reference` (one per source
/// vertex, e.g. the map before a refinement) when that flips fewer of its faces.
pub fn untangle_with_reference(
    source: &MeshGeometry<'_>,
    target: &MeshGeometry<'_>,
    map: &mut [SurfacePoint],
    reference: Option<&[SurfacePoint]>,
    opts: &UntangleOptions,
) -> UntangleInfo {
    let mut ctx = Ctx::new(source, target);
    let (source, target) = (source.mesh(), target.mesh());
    ctx.reference = reference.filter(|r| r.len() == map.len());
    ctx.light_fills = opts.light_fills;
    let mut pos: Vec<[f64; 3]> = map.iter().map(|p| p.position(target)).collect();
    let mut bad = ctx.flipped(map, &pos);
    let mut info = UntangleInfo {
        flipped_before: bad.len(),
        ..Default::default()
    };
    let nv = source.n_vertices();
    let mut stamp = vec![0usize; nv];
    let mut round = 0;
    loop {
        let mut pass = 0;
        while !bad.is_empty() && pass < opts.passes {
            pass += 1;
            info.passes += 1;
            let moves_before = info.moves;
            barrier_pass(&ctx, map, &mut pos, &bad, pass, &mut stamp, opts, &mut info);
            bad = ctx.flipped(map, &pos);
            if info.moves == moves_before {
                break;
            }
        }
        if bad.is_empty() || round >= opts.rounds {
            break;
        }
        round += 1;
        info.regions += ctx.reembed(map, &mut pos, &bad, round);
        bad = ctx.flipped(map, &pos);
    }
    info.flipped_after = bad.len();
    info
}

/// A barrier-constrained step: each source vertex v, in ascending order, moves to
/// `proposals[v]` when that flips and collapses no more of v's incident faces than its current
/// point does (Gauss-Seidel: later vertices see the earlier moves). Moving v changes only its
/// incident faces, so **the number of flipped faces never increases**. `map` and `proposals`
/// hold one target point per source vertex; a `proposals` of another length moves nothing.
/// Returns the vertices moved.
pub fn move_without_new_flips(
    source: &MeshGeometry<'_>,
    target: &MeshGeometry<'_>,
    map: &mut [SurfacePoint],
    proposals: &[SurfacePoint],
) -> usize {
    let ctx = Ctx::new(source, target);
    let target = target.mesh();
    if proposals.len() != map.len() {
        return 0;
    }
    let mut pos: Vec<[f64; 3]> = map.iter().map(|p| p.position(target)).collect();
    let mut moved = 0;
    for v in 0..map.len() {
        if proposals[v] == map[v] {
            continue;
        }
        let before = ctx.ring(map, &pos, v);
        let (old_point, old_pos) = (map[v], pos[v]);
        map[v] = proposals[v];
        pos[v] = map[v].position(target);
        let after = ctx.ring(map, &pos, v);
        if after.flipped <= before.flipped && after.collapsed <= before.collapsed {
            moved += 1;
        } else {
            map[v] = old_point;
            pos[v] = old_pos;
        }
    }
    moved
}

/// One Gauss-Seidel pass of the module doc over the corners of `bad`, dilated by
/// `min(pass - 1, 2)` rings (`stamp`: scratch marks, one per source vertex).
#[allow(clippy::too_many_arguments)]
fn barrier_pass(
    ctx: &Ctx<'_>,
    map: &mut [SurfacePoint],
    pos: &mut [[f64; 3]],
    bad: &[usize],
    pass: usize,
    stamp: &mut [usize],
    opts: &UntangleOptions,
    info: &mut UntangleInfo,
) {
    let mark = info.passes;
    let mut verts: Vec<usize> = bad
        .iter()
        .flat_map(|&f| ctx.source.faces[f].iter().map(|&v| v as usize))
        .collect();
    for &v in &verts {
        stamp[v] = mark;
    }
    for _ in 0..(pass - 1).min(2) {
        let mut grown = Vec::new();
        for &v in &verts {
            for &u in &ctx.nbrs[v] {
                if stamp[u as usize] != mark {
                    stamp[u as usize] = mark;
                    grown.push(u as usize);
                }
            }
        }
        verts.extend(grown);
    }
    verts.sort_unstable();
    verts.dedup();
    for v in verts {
        if ctx.nbrs[v].is_empty() {
            continue;
        }
        let old = ctx.ring(map, pos, v);
        let mut faces: Vec<u32> = ctx.nbrs[v].iter().map(|&u| map[u as usize].face).collect();
        faces.push(map[v].face);
        let (old_p, old_x) = (map[v], pos[v]);
        let try_at = |x: [f64; 3], map: &mut [SurfacePoint], pos: &mut [[f64; 3]]| {
            let Some(q) = ctx.project(x, &faces) else {
                return false;
            };
            map[v] = q;
            pos[v] = q.position(ctx.target);
            if old.improved_by(&ctx.ring(map, pos, v)) {
                return true;
            }
            map[v] = old_p;
            pos[v] = old_x;
            false
        };
        let flipped = old.flipped > 0;
        let mut done = ctx
            .barrier_step(map, pos, v, flipped, opts.margin)
            .is_some_and(|x| try_at(x, map, pos));
        if !done && flipped {
            let mean = scale(
                ctx.nbrs[v]
                    .iter()
                    .fold([0.0; 3], |s, &u| add(s, pos[u as usize])),
                1.0 / ctx.nbrs[v].len() as f64,
            );
            for a in [1.0, 0.5, 0.25] {
                if try_at(add(scale(old_x, 1.0 - a), scale(mean, a)), map, pos) {
                    done = true;
                    break;
                }
            }
        }
        if done {
            info.moves += 1;
        }
    }
}

mod region;
#[cfg(test)]
mod tests;
