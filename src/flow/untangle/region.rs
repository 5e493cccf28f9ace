//! Region re-embedding of [`super`] (module doc there, "Regions").

use super::{Ctx, Orientation};
use crate::mesh::{SurfacePoint, add, dot, norm, scale, sub};

impl Ctx<'_> {
    /// Region re-embedding of the module doc around the faces `bad`, dilated by `rings`
    /// source rings. Returns the number of regions kept.
    pub(super) fn reembed(
        &self,
        map: &mut [SurfacePoint],
        pos: &mut [[f64; 3]],
        bad: &[usize],
        rings: usize,
    ) -> usize {
        let nv = self.source.n_vertices();
        let mut inside = vec![false; nv];
        let mut set: Vec<usize> = bad
            .iter()
            .flat_map(|&f| self.source.faces[f].iter().map(|&v| v as usize))
            .collect();
        set.iter().for_each(|&v| inside[v] = true);
        for _ in 0..rings {
            let mut grown = Vec::new();
            for &v in &set {
                for &u in &self.nbrs[v] {
                    if !inside[u as usize] {
                        inside[u as usize] = true;
                        grown.push(u as usize);
                    }
                }
            }
            set.extend(grown);
        }
        let mut seen = vec![false; nv];
        let mut kept = 0;
        for &v0 in &set {
            if seen[v0] {
                continue;
            }
            // the connected component of v0 in the dilated set
            let mut comp = vec![v0];
            seen[v0] = true;
            let mut i = 0;
            while i < comp.len() {
                for &u in &self.nbrs[comp[i]] {
                    let u = u as usize;
                    if inside[u] && !seen[u] {
                        seen[u] = true;
                        comp.push(u);
                    }
                }
                i += 1;
            }
            if comp.len() <= MAX_REGION && self.reembed_region(map, pos, &comp, &inside) {
                kept += 1;
            }
        }
        kept
    }

    /// Re-embed one region (its vertices `comp`, `inside` marks every dilated vertex): positions
    /// by Gauss-Seidel on the mean-value Laplacian with the region's border fixed, projected on
    /// the target; kept when it is [`better`]: no more faces around it flipped, fewer flipped or
    /// collapsed in all.
    fn reembed_region(
        &self,
        map: &mut [SurfacePoint],
        pos: &mut [[f64; 3]],
        comp: &[usize],
        inside: &[bool],
    ) -> bool {
        let mut faces: Vec<usize> = comp
            .iter()
            .flat_map(|&v| self.src_topo.vertex_faces[v].iter().map(|&f| f as usize))
            .collect();
        faces.sort_unstable();
        faces.dedup();
        let count = |map: &[SurfacePoint], pos: &[[f64; 3]]| {
            faces
                .iter()
                .fold((0, 0), |(fl, co), &f| match self.face(map, pos, f).0 {
                    Orientation::Flipped => (fl + 1, co),
                    Orientation::Collapsed => (fl, co + 1),
                    Orientation::Fine => (fl, co),
                })
        };
        let before = count(map, pos);
        if !comp
            .iter()
            .any(|&v| self.nbrs[v].iter().any(|&u| !inside[u as usize]))
        {
            return false; // no border to interpolate from
        }
        // Floater's mean-value weights of the source: tan(theta/2) / |x_u - x_v| per face corner
        let local: std::collections::HashMap<usize, usize> =
            comp.iter().enumerate().map(|(i, &v)| (v, i)).collect();
        let mut weights: Vec<Vec<(usize, f64)>> = vec![Vec::new(); comp.len()];
        for (i, &v) in comp.iter().enumerate() {
            for &f in &self.src_topo.vertex_faces[v] {
                let tri = self.source.faces[f as usize];
                let Some(c) = tri.iter().position(|&w| w as usize == v) else {
                    continue;
                };
                let (a, b) = (tri[(c + 1) % 3] as usize, tri[(c + 2) % 3] as usize);
                let x = self.source.vertices[v];
                let (da, db) = (
                    sub(self.source.vertices[a], x),
                    sub(self.source.vertices[b], x),
                );
                let (la, lb) = (norm(da), norm(db));
                if la == 0.0 || lb == 0.0 {
                    continue;
                }
                let cos = (dot(da, db) / (la * lb)).clamp(-1.0, 1.0);
                let t = (0.5 * cos.acos()).tan();
                weights[i].push((a, t / la));
                weights[i].push((b, t / lb));
            }
        }
        let old: Vec<(SurfacePoint, [f64; 3])> = comp.iter().map(|&v| (map[v], pos[v])).collect();
        // `sweeps` Gauss-Seidel sweeps from the current images (border images fixed)
        let fill = |pos: &[[f64; 3]], sweeps: usize| -> Vec<[f64; 3]> {
            let mut x: Vec<[f64; 3]> = old.iter().map(|&(_, x)| x).collect();
            for _ in 0..sweeps {
                for i in 0..comp.len() {
                    let (mut s, mut ws) = ([0.0; 3], 0.0);
                    for &(u, w) in &weights[i] {
                        let p = local.get(&u).map_or(pos[u], |&j| x[j]);
                        s = add(s, scale(p, w));
                        ws += w;
                    }
                    if ws > 0.0 {
                        x[i] = scale(s, 1.0 / ws);
                    }
                }
            }
            x
        };
        // candidate target faces: around the current images of the region and its border
        let cand = self.expand(comp.iter().flat_map(|&v| {
            std::iter::once(map[v].face).chain(self.nbrs[v].iter().map(|&u| map[u as usize].face))
        }));
        let place = |map: &mut [SurfacePoint], pos: &mut [[f64; 3]], x: &[[f64; 3]]| {
            for (i, &v) in comp.iter().enumerate() {
                let (p, q) = old[i];
                (map[v], pos[v]) = (p, q);
                if let Some(q) = self.closest(x[i], &cand) {
                    map[v] = q;
                    pos[v] = q.position(self.target);
                }
            }
        };
        let x = fill(pos, GS_ITERATIONS);
        place(map, pos, &x);
        let mut after = count(map, pos);
        let harmonic_kept = better(after, before);
        if harmonic_kept && self.light_fills {
            // the least smoothing that unfolds the region as well keeps more of the input map
            // (FAUST tr_reg_088 -> tr_reg_089: the full harmonic fill of a crumpled patch moved
            // its points by up to 0.1 sqrt(area))
            let mut light = false;
            for sweeps in LIGHT_SWEEPS {
                place(map, pos, &fill(pos, sweeps));
                let c = count(map, pos);
                if c.0 <= after.0 && c.0 + c.1 <= after.0 + after.1 {
                    after = c;
                    light = true;
                    break;
                }
            }
            if !light {
                place(map, pos, &x); // back to the full fill (the projection is deterministic)
            }
        }
        let restore =
            |map: &mut [SurfacePoint], pos: &mut [[f64; 3]], pts: &[(SurfacePoint, [f64; 3])]| {
                for (&v, &(p, x)) in comp.iter().zip(pts) {
                    map[v] = p;
                    pos[v] = x;
                }
            };
        if let Some(r) = self.reference {
            // the reference's points plus the harmonic blend of the border's offsets from it
            let harmonic: Vec<(SurfacePoint, [f64; 3])> =
                comp.iter().map(|&v| (map[v], pos[v])).collect();
            restore(map, pos, &old);
            let offset = |u: usize| sub(pos[u], r[u].position(self.target));
            let mut d = vec![[0.0; 3]; comp.len()];
            for _ in 0..GS_ITERATIONS {
                for i in 0..comp.len() {
                    let (mut s, mut ws) = ([0.0; 3], 0.0);
                    for &(u, w) in &weights[i] {
                        let p = local.get(&u).map_or_else(|| offset(u), |&j| d[j]);
                        s = add(s, scale(p, w));
                        ws += w;
                    }
                    if ws > 0.0 {
                        d[i] = scale(s, 1.0 / ws);
                    }
                }
            }
            let cand = self.expand(comp.iter().flat_map(|&v| [r[v].face, map[v].face]));
            for (i, &v) in comp.iter().enumerate() {
                if let Some(q) = self.closest(add(r[v].position(self.target), d[i]), &cand) {
                    map[v] = q;
                    pos[v] = q.position(self.target);
                }
            }
            let back = count(map, pos);
            if better(back, if harmonic_kept { after } else { before }) {
                return true;
            }
            restore(map, pos, &harmonic);
        }
        if !harmonic_kept {
            restore(map, pos, &old);
        }
        harmonic_kept
    }
}

/// Whether a region's `(flipped, collapsed)` face counts `new` improve on `old`: no more flipped
/// faces and fewer bad ones in all. A collapsed face (zero image area) may replace a flipped one:
/// a fold whose reference points remove a thousand flips but collapse a few faces is taken (the
/// passes that follow move only the corners of flipped faces; on SCAPE71 the final maps'
/// collapsed faces went from 0.057% to 0.065%, flipped from 0.78% to 0.27%).
fn better(new: (usize, usize), old: (usize, usize)) -> bool {
    new.0 <= old.0 && new.0 + new.1 < old.0 + old.1
}

/// Largest region (vertices) the re-embedding treats, and its Gauss-Seidel sweeps.
const MAX_REGION: usize = 2000;
const GS_ITERATIONS: usize = 200;
/// Lighter fills tried, in order, once the full one unfolds a region: the first that leaves no
/// more flipped and bad faces in it is kept.
const LIGHT_SWEEPS: [usize; 3] = [5, 20, 60];

#[cfg(test)]
mod tests {
    use super::better;

    #[test]
    fn a_region_is_better_with_fewer_bad_faces_and_no_more_flips() {
        // a crumpled patch replaced by its reference: many flips gone, a few faces collapsed
        assert!(better((85, 4), (1258, 0)));
        assert!(better((0, 0), (1, 0)));
        assert!(better((3, 0), (3, 2)));
        // as many bad faces, or more flips, is not better
        assert!(!better((0, 1), (1, 0)));
        assert!(!better((5, 0), (5, 0)));
        assert!(!better((2, 0), (1, 9)));
    }
}
