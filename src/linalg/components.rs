//! One component search: a union-find with path halving where the smaller root wins (so every
//! root is the smallest element of its set and labels are deterministic), and the connected
//! components of the vertex graph of a triangle list.

/// Disjoint sets over `0..n` (path halving; the smaller root wins a union).
#[derive(Clone, Debug)]
pub struct UnionFind(Vec<u32>);

impl UnionFind {
    pub fn new(n: usize) -> Self {
        UnionFind((0..n as u32).collect())
    }

    /// The root of `x`: the smallest element of its set.
    pub fn find(&mut self, mut x: u32) -> u32 {
        while self.0[x as usize] != x {
            let p = self.0[self.0[x as usize] as usize];
            self.0[x as usize] = p;
            x = p;
        }
        x
    }

    /// Merge the sets of `a` and `b`.
    pub fn union(&mut self, a: u32, b: u32) {
        let (a, b) = (self.find(a), self.find(b));
        if a != b {
            let (lo, hi) = (a.min(b), a.max(b));
            self.0[hi as usize] = lo;
        }
    }
}

/// Connected components of the vertex graph of `faces` over `n` vertices (a vertex in no face is
/// its own component): the root (smallest vertex id) of each vertex's component.
pub fn vertex_component_roots(n: usize, faces: &[[u32; 3]]) -> Vec<u32> {
    let mut uf = UnionFind::new(n);
    for f in faces {
        uf.union(f[0], f[1]);
        uf.union(f[0], f[2]);
    }
    (0..n as u32).map(|v| uf.find(v)).collect()
}

/// [`vertex_component_roots`] as labels `0..count` numbered in the order of their smallest
/// vertex id, and the count.
pub fn vertex_components(n: usize, faces: &[[u32; 3]]) -> (Vec<usize>, usize) {
    let roots = vertex_component_roots(n, faces);
    let mut id = vec![usize::MAX; n];
    let mut count = 0;
    let labels = roots
        .iter()
        .map(|&r| {
            let r = r as usize;
            if id[r] == usize::MAX {
                id[r] = count;
                count += 1;
            }
            id[r]
        })
        .collect();
    (labels, count)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_triangle_is_one_component_and_isolated_vertices_are_their_own() {
        // Roots of f[1] and f[2] both below f[0]'s: all three stay together.
        let (c, k) = vertex_components(7, &[[5, 3, 1], [0, 2, 6]]);
        assert_eq!(k, 3);
        assert_eq!(c, vec![0, 1, 0, 1, 2, 1, 0]);
        assert_eq!(
            vertex_component_roots(7, &[[5, 3, 1]]),
            vec![0, 1, 2, 1, 4, 1, 6]
        );
    }
}
