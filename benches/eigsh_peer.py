#!/usr/bin/env python3
"""scipy peer of `flowmatch bench eigen`.

Reads the exact matrices written by flowmatch (L as a MatrixMarket file, the lumped mass as
a .npy vector), runs scipy.sparse.linalg.eigsh(L, k, M=A, sigma=SIGMA, which='LM') (ARPACK in
shift-invert mode, SuperLU factorisation of L - sigma A), and prints ONE JSON object with the
wall time of the factor+solve, the eigenvalues, the peak resident memory (VmHWM) and the BLAS
thread count it ran with (threadpoolctl, when installed; the caller sets OMP_NUM_THREADS,
OPENBLAS_NUM_THREADS, MKL_NUM_THREADS).

usage: eigsh_peer.py DIR K SIGMA [REPEATS]
  DIR contains L.mtx and mass.npy.
"""
import json
import sys
import time

import numpy as np
import scipy
import scipy.io
import scipy.sparse as sp
import scipy.sparse.linalg as sla


def vmhwm_bytes():
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def blas_threads():
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return None
    return [{"api": p.get("internal_api"), "num_threads": p.get("num_threads")}
            for p in threadpool_info()]


def main():
    d, k, sigma = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    repeats = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    t = time.perf_counter()
    L = scipy.io.mmread(f"{d}/L.mtx").tocsc()
    mass = np.load(f"{d}/mass.npy")
    A = sp.diags(mass).tocsc()
    load_s = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        evals, evecs = sla.eigsh(L, k=k, M=A, sigma=sigma, which="LM")
        times.append(time.perf_counter() - t)
    order = np.argsort(evals)
    evals = evals[order]
    evecs = evecs[:, order]
    # residuals ||L x - lambda A x|| / ||A x||
    R = L @ evecs - (A @ evecs) * evals[None, :]
    res = np.linalg.norm(R, axis=0) / np.linalg.norm(A @ evecs, axis=0)
    G = evecs.T @ (mass[:, None] * evecs)
    print(json.dumps({
        "scipy": scipy.__version__,
        "numpy": np.__version__,
        "n": int(L.shape[0]),
        "k": k,
        "sigma": sigma,
        "load_s": load_s,
        "eigsh_s": times,
        "eigsh_min_s": min(times),
        "evals": evals.tolist(),
        "max_residual": float(res.max()),
        "orthonormality_error": float(np.abs(G - np.eye(k)).max()),
        "peak_rss_bytes": vmhwm_bytes(),
        "blas_threads": blas_threads(),
    }))


if __name__ == "__main__":
    main()
