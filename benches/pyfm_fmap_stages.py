#!/usr/bin/env python3
"""Peer of `flowmatch bench fmap`: pyFM's descriptors + fit + NN conversion, timed per stage.

    python3 benches/pyfm_fmap_stages.py SOURCE.off TARGET.off --k 150 --repeats 3 [--kdtree]

Settings are those of /work/shared/peers/pyfm_baseline.py (pyfmaps 1.3.1): meshes loaded with
area_normalize=True, center=True; FunctionalMapping(mesh1=TARGET, mesh2=SOURCE); process(k)
(not timed here); WKS + HKS with n_descr=100, subsample_step=2, k_descr=min(128, k);
fit(K=30, w_descr=1, w_lap=0.1, w_dcomm=1, w_orient=1, optinit="zeros"); get_p2p(use_adj=False).
Each stage is timed `--repeats` times and the minimum is reported (seconds).
With --kdtree, also times scipy cKDTree nearest-neighbour queries of the 12.5k source rows of
Phi among the target rows at 30 and at k dimensions (a k-d tree reference for the NN choice).
Prints one JSON object on stdout.
"""
import argparse, json, time, warnings
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("source"); ap.add_argument("target")
    ap.add_argument("--k", type=int, default=150); ap.add_argument("--k-fit", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=3); ap.add_argument("--kdtree", action="store_true")
    a = ap.parse_args()
    warnings.filterwarnings("ignore")
    np.random.seed(0)
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh
    import pyFM.signatures as sg

    t = time.perf_counter()
    model = FunctionalMapping(TriMesh.load(a.target, area_normalize=True, center=True),
                              TriMesh.load(a.source, area_normalize=True, center=True))
    model.mesh1.process(k=a.k); model.mesh2.process(k=a.k)
    setup = time.perf_counter() - t
    kd = min(128, a.k)
    best = {"descriptors": np.inf, "fit": np.inf, "nn_conversion": np.inf}
    for _ in range(a.repeats):
        t = time.perf_counter()
        model.compute_spectral_descriptors(n_descr=100, descr_type="WKS", k_descr=kd,
                                           subsample_step=2, normalization="l2")
        h1 = sg.mesh_HKS(model.mesh1, 100, k=kd)[:, ::2]
        h2 = sg.mesh_HKS(model.mesh2, 100, k=kd)[:, ::2]
        model.add_descriptors(h1, h2, normalize=True)
        best["descriptors"] = min(best["descriptors"], time.perf_counter() - t)
        t = time.perf_counter()
        model.fit(K=a.k_fit, w_descr=1.0, w_lap=0.1, w_dcomm=1.0, w_orient=1.0,
                  orient_reversing=False, optinit="zeros", verbose=False)
        best["fit"] = min(best["fit"], time.perf_counter() - t)
        t = time.perf_counter()
        p2p = model.get_p2p(use_adj=False)
        best["nn_conversion"] = min(best["nn_conversion"], time.perf_counter() - t)
    out = {"peer": "pyFM (pyfmaps)", "k": a.k, "k_fit": a.k_fit, "repeats": a.repeats,
           "n_source": int(model.mesh2.n_vertices), "n_target": int(model.mesh1.n_vertices),
           "setup_s": setup, "stages_s": best, "total_s": sum(best.values()),
           "n_descr_columns": int(model.descr1.shape[1])}
    if a.kdtree:
        from scipy.spatial import cKDTree
        kdt = {}
        for d in (30, a.k):
            e1 = np.ascontiguousarray(model.mesh1.eigenvectors[:, :d])
            e2 = np.ascontiguousarray(model.mesh2.eigenvectors[:, :d])
            t = time.perf_counter()
            cKDTree(e1).query(e2, k=1)
            kdt[str(d)] = time.perf_counter() - t
        out["ckdtree_query_s"] = kdt
    print(json.dumps(out))


if __name__ == "__main__":
    main()
