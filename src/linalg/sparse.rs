//! The sparse matrix type of the library's operators: [`sprs::CsMat<f64>`] in CSC storage
//! (`usize` indices), assembled from [`sprs::TriMat`] triplets by [`assemble`], and seen by faer
//! through [`csc_view`] (the same index and value slices: nothing is copied).

use super::FactorError;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use sprs::{CsMat, TriMat};

/// CSC matrix (rows x cols) of the triplets of `tri`, duplicates summed.
///
/// The order in which duplicates are summed is fixed: the triplets are grouped by column in
/// input order, each column's triplet indices sorted by row with `slice::sort_unstable_by_key`,
/// and [`TriMat::to_csc`] then adds them up in that order. This is the order of faer's
/// `SparseColMat::try_new_from_triplets`, which assembled the operators before sprs: the
/// matrices, and so every output, are bit-identical to that version's (tested).
pub fn assemble(tri: &TriMat<f64>) -> CsMat<f64> {
    let (rows, cols, vals) = (tri.row_inds(), tri.col_inds(), tri.data());
    let ncols = tri.cols();
    let mut start = vec![0usize; ncols + 1];
    for &c in cols {
        start[c + 1] += 1;
    }
    for j in 0..ncols {
        start[j + 1] += start[j];
    }
    let mut next = start.clone();
    let mut order = vec![0usize; cols.len()];
    for (i, &c) in cols.iter().enumerate() {
        order[next[c]] = i;
        next[c] += 1;
    }
    for w in start.windows(2) {
        order[w[0]..w[1]].sort_unstable_by_key(|&i| (rows[i], cols[i]));
    }
    let mut sorted = TriMat::with_capacity(tri.shape(), order.len());
    for i in order {
        sorted.add_triplet(rows[i], cols[i], vals[i]);
    }
    sorted.to_csc()
}

/// faer's view of a CSC matrix: the column pointers, row indices and values of `m` themselves.
pub fn csc_view(m: &CsMat<f64>) -> Result<SparseColMatRef<'_, usize, f64>, FactorError> {
    if !m.is_csc() {
        return Err(FactorError::NotCsc);
    }
    let symbolic = SymbolicSparseColMatRef::new_checked(
        m.rows(),
        m.cols(),
        m.indptr().into_raw_storage(),
        None,
        m.indices(),
    );
    Ok(SparseColMatRef::new(symbolic, m.data()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::Rng;
    use faer::sparse::{SparseColMat, Triplet};

    #[test]
    fn assembly_sums_duplicates_in_faer_order_and_the_view_shares_memory() {
        // Many duplicates per entry, in a shuffled order, with values whose sums depend on the
        // order: the result equals faer's own assembly bit for bit.
        let (n, m) = (9, 7);
        let mut rng = Rng::new(11);
        let mut tri = TriMat::new((n, m));
        let mut faer_trip = Vec::new();
        for _ in 0..2000 {
            let (i, j) = (rng.below(n), rng.below(m));
            let v = (rng.uniform() - 0.5) * 10f64.powi(rng.below(12) as i32 - 6);
            tri.add_triplet(i, j, v);
            faer_trip.push(Triplet::new(i, j, v));
        }
        let a = assemble(&tri);
        let b = SparseColMat::<usize, f64>::try_new_from_triplets(n, m, &faer_trip).unwrap();
        let view = csc_view(&a).unwrap();
        assert_eq!(view.symbolic().col_ptr(), b.symbolic().col_ptr());
        assert_eq!(view.symbolic().row_idx(), b.symbolic().row_idx());
        let same = view
            .val()
            .iter()
            .zip(b.val())
            .all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same, "values differ from faer's assembly");
        assert_eq!(view.val().as_ptr(), a.data().as_ptr());
        assert_eq!(view.symbolic().row_idx().as_ptr(), a.indices().as_ptr());
        // a CSR matrix is refused
        assert_eq!(csc_view(&a.to_csr()).unwrap_err(), FactorError::NotCsc);
    }
}
