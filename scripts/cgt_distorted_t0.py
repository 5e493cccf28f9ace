#!/usr/bin/env python3
"""Inputs for the recovery experiment of issue 4 on a pair with identity ground truth (SCAPE):
C = C_gt and a continuous but distorted initial map T0.

USAGE
  python3 scripts/cgt_distorted_t0.py --flowmatch target/release/flowmatch \
      --source S.off --target T.off [--k 150] [--amplitude 0.06] --out-dir DIR

Writes DIR/C_gt.npy (k x k, C order: `Phi_N^T A_N Phi_M` in the bases that `flowmatch basis`
computes, i.e. the functional map of the identity vertex map, DESIGN.md §1) and DIR/t0.json
(`{"face": [...], "bary": [...]}`): every target vertex x is moved by the smooth displacement
`amplitude * sqrt(area) * (sin(2 pi y / L), sin(2 pi z / L), sin(2 pi x / L))` (L = bounding box
diagonal; its tangential part at x, from area-weighted vertex normals) and projected back onto the target by its closest point (exact point-triangle
distance over the 32 faces with the nearest centroids). Source vertex v goes to the projection
of target vertex v: a continuous map (closest-point projection of a smooth displacement)
whose error is controlled by the amplitude. Then run
  flowmatch match S T --init DIR/t0.json --fmap DIR/C_gt.npy --ground-truth identity
"""
import argparse, json, os, subprocess
import numpy as np
from scipy.spatial import cKDTree


def read_off(p):
    tok = open(p).read().split()
    i = 1 if tok[0].upper() == "OFF" else 0
    n, f = int(tok[i]), int(tok[i + 1])
    i += 3
    v = np.array(tok[i:i + 3 * n], float).reshape(n, 3)
    i += 3 * n
    faces = np.array(tok[i:i + 4 * f], int).reshape(f, 4)[:, 1:]
    return v, faces


def closest_on_triangles(p, a, b, c):
    """Closest points (barycentric) of points p (m,3) on triangles (m,3) each (Ericson 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    m = len(p)
    bary = np.zeros((m, 3))
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
    bary[:] = np.stack([1 - v - w, v, w], 1)
    # vertex and edge regions
    r = (d1 <= 0) & (d2 <= 0); bary[r] = [1, 0, 0]
    r2 = (d3 >= 0) & (d4 <= d3) & ~r; bary[r2] = [0, 1, 0]
    r3 = (d6 >= 0) & (d5 <= d6) & ~r & ~r2; bary[r3] = [0, 0, 1]
    done = r | r2 | r3
    e = (vc <= 0) & (d1 >= 0) & (d3 <= 0) & ~done
    t = d1[e] / (d1[e] - d3[e]); bary[e] = np.stack([1 - t, t, 0 * t], 1); done |= e
    e = (vb <= 0) & (d2 >= 0) & (d6 <= 0) & ~done
    t = d2[e] / (d2[e] - d6[e]); bary[e] = np.stack([1 - t, 0 * t, t], 1); done |= e
    e = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0) & ~done
    t = (d4[e] - d3[e]) / ((d4[e] - d3[e]) + (d5[e] - d6[e]))
    bary[e] = np.stack([0 * t, 1 - t, t], 1)
    q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return bary, ((q - p) ** 2).sum(1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--flowmatch", required=True)
    ap.add_argument("--source", required=True)
    ap.add_argument("--target", required=True)
    ap.add_argument("--k", type=int, default=150)
    ap.add_argument("--amplitude", type=float, default=0.06)
    ap.add_argument("--out-dir", required=True)
    a = ap.parse_args()
    os.makedirs(a.out_dir, exist_ok=True)
    bases = []
    for name, mesh in (("source", a.source), ("target", a.target)):
        d = os.path.join(a.out_dir, "basis_" + name)
        subprocess.run([a.flowmatch, "basis", mesh, "--k", str(a.k), "--out-dir", d],
                       check=True, capture_output=True)
        bases.append((np.load(os.path.join(d, "evecs.npy")), np.load(os.path.join(d, "mass.npy"))))
    (phi_n, mass_n), (phi_m, _) = bases
    if phi_n.shape[0] != phi_m.shape[0]:
        raise SystemExit("identity ground truth needs meshes with the same vertex count")
    c_gt = phi_n.T @ (mass_n[:, None] * phi_m)
    np.save(os.path.join(a.out_dir, "C_gt.npy"), np.ascontiguousarray(c_gt))

    v, f = read_off(a.target)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum()
    diag = np.linalg.norm(v.max(0) - v.min(0))
    s = 2 * np.pi / diag
    disp = np.stack([np.sin(s * v[:, 1]), np.sin(s * v[:, 2]), np.sin(s * v[:, 0])], 1)
    # tangential part only (area-weighted vertex normals): a normal push would fold the projection
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for c in range(3):
        np.add.at(vn, f[:, c], fn)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True) + 1e-300
    disp -= (disp * vn).sum(1, keepdims=True) * vn
    p = v + a.amplitude * np.sqrt(area) * disp
    cent = v[f].mean(1)
    _, cand = cKDTree(cent).query(p, k=32)
    best_d = np.full(len(p), np.inf)
    best_f = np.zeros(len(p), int)
    best_b = np.zeros((len(p), 3))
    for j in range(cand.shape[1]):
        fj = cand[:, j]
        tri = f[fj]
        bary, d = closest_on_triangles(p, v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]])
        better = d < best_d
        best_d[better], best_f[better], best_b[better] = d[better], fj[better], bary[better]
    best_b = np.clip(best_b, 0, 1)
    best_b /= best_b.sum(1, keepdims=True)
    json.dump({"face": best_f.tolist(), "bary": best_b.tolist()},
              open(os.path.join(a.out_dir, "t0.json"), "w"))
    q = (best_b[:, :, None] * v[f[best_f]]).sum(1)
    print(json.dumps({"k": a.k, "amplitude": a.amplitude,
                      "t0_euclidean_error_mean": float(np.linalg.norm(q - v, axis=1).mean() / np.sqrt(area))}))


if __name__ == "__main__":
    main()
