#!/usr/bin/env python3
"""Laplace-Beltrami basis with scipy, in flowmatch's convention, written like `flowmatch basis`.

    python3 scripts/scipy_basis.py MESH.off --k 150 --out-dir DIR

Same operator as src/spectral: PSD cotangent stiffness L (weak form, half-cotangent per corner)
and lumped barycentric mass A (one third of incident face areas); eigsh(L, k, M=A, sigma) with
sigma = -0.01 / area (pyFM's -0.01 on unit area). Writes evals.npy (k), evecs.npy (n x k, C
order), mass.npy (n). Used for the SCAPE evaluation while the sparse Rust solver is not on main.
"""
import argparse, os, time
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh


def read_off(path):
    with open(path) as f:
        toks = f.read().split()
    assert toks[0].upper().endswith("OFF")
    nv, nf = int(toks[1]), int(toks[2])
    v = np.array(toks[4:4 + 3 * nv], dtype=float).reshape(nv, 3)
    rest = np.array(toks[4 + 3 * nv:4 + 3 * nv + 4 * nf], dtype=np.int64).reshape(nf, 4)
    assert (rest[:, 0] == 3).all()
    return v, rest[:, 1:]


def operators(v, f):
    n = len(v)
    I, J, W = [], [], []
    for c in range(3):
        i, j, o = f[:, (c + 1) % 3], f[:, (c + 2) % 3], f[:, c]
        u, w = v[i] - v[o], v[j] - v[o]
        cot = (u * w).sum(1) / np.linalg.norm(np.cross(u, w), axis=1)
        I += [i, j, i, j]; J += [j, i, i, j]; W += [-0.5 * cot, -0.5 * cot, 0.5 * cot, 0.5 * cot]
    L = sp.csc_matrix((np.concatenate(W), (np.concatenate(I), np.concatenate(J))), shape=(n, n))
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    mass = np.zeros(n)
    for c in range(3):
        np.add.at(mass, f[:, c], area / 3)
    return L, mass


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mesh"); ap.add_argument("--k", type=int, default=150); ap.add_argument("--out-dir", required=True)
    a = ap.parse_args()
    v, f = read_off(a.mesh)
    t = time.perf_counter()
    L, mass = operators(v, f)
    evals, evecs = eigsh(L, k=a.k, M=sp.diags(mass), sigma=-0.01 / mass.sum())
    o = np.argsort(evals); evals, evecs = evals[o], evecs[:, o]
    os.makedirs(a.out_dir, exist_ok=True)
    np.save(os.path.join(a.out_dir, "evals.npy"), evals)
    np.save(os.path.join(a.out_dir, "evecs.npy"), np.ascontiguousarray(evecs))
    np.save(os.path.join(a.out_dir, "mass.npy"), mass)
    print(f"{a.mesh}: n={len(v)} k={a.k} {time.perf_counter() - t:.2f}s -> {a.out_dir}")


if __name__ == "__main__":
    main()
