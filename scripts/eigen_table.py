#!/usr/bin/env python3
"""Eigenbasis against scipy's eigsh, both sides on the same threads (issue 15): docs/results/eigen.md.

Runs `flowmatch bench eigen MESH --k 150 --subdivide S --repeats R --threads T` for each
subdivision level S and thread count T given (the peer, scipy eigsh shift-invert, runs in the
same invocation on as many BLAS threads), saves each JSON object as DIR/sub{S}_t{T}.json and
writes the page from every DIR/*.json present (`--render-only`: only the page).

USAGE
  python3 scripts/eigen_table.py --bin target/release/flowmatch \
      --mesh ../shared/data/scape/Meshes/mesh000.off --subdivide 0 1 --threads 2 1 \
      --dir docs/results/eigen --out docs/results/eigen.md
"""
import argparse, glob, json, os, shlex, subprocess, sys, time

ap = argparse.ArgumentParser()
ap.add_argument("--bin", default="target/release/flowmatch")
ap.add_argument("--mesh", default="../shared/data/scape/Meshes/mesh000.off")
ap.add_argument("--subdivide", type=int, nargs="*", default=[0, 1])
ap.add_argument("--threads", type=int, nargs="*", default=[2, 1])
ap.add_argument("--k", type=int, default=150)
ap.add_argument("--dir", default="docs/results/eigen")
ap.add_argument("--out", default="docs/results/eigen.md")
ap.add_argument("--render-only", action="store_true")
a = ap.parse_args()

os.makedirs(a.dir, exist_ok=True)
if not a.render_only:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    for s in a.subdivide:
        for t in a.threads:
            cmd = [a.bin, "bench", "eigen", a.mesh, "--k", str(a.k), "--subdivide", str(s),
                   "--repeats", "3" if s == 0 else "2", "--threads", str(t)]
            load_before = os.getloadavg()[0]
            started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
            rec = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
            rec["command"] = " ".join(shlex.quote(c) for c in ["flowmatch"] + cmd[1:])
            rec["started"], rec["commit"] = started, commit
            rec["load_before_after"] = [load_before, os.getloadavg()[0]]
            with open(os.path.join(a.dir, f"sub{s}_t{t}.json"), "w") as f:
                json.dump(rec, f, indent=1)
            print(f"subdivide {s}, {t} threads: ratio {rec['ratio_min_ours_over_scipy']:.2f}",
                  file=sys.stderr)

recs = []
for p in sorted(glob.glob(os.path.join(a.dir, "sub*_t*.json"))):
    with open(p) as f:
        recs.append(json.load(f))
if not recs:
    sys.exit("no runs in " + a.dir)
recs.sort(key=lambda r: (r["subdivide"], -r["threads"]))


def secs(xs):
    return ", ".join(f"{x:.2f}" for x in xs)


L = ["# Eigenbasis against scipy eigsh", "",
     "Written by `scripts/eigen_table.py` (commands below; each run's JSON in "
     f"`{a.dir}/`). `flowmatch bench eigen` computes the k = {a.k} Laplace-Beltrami eigenbasis of "
     "the mesh and, in the same invocation, runs scipy's `eigsh` (shift-invert, the same shift "
     "and matrices) with `OMP_NUM_THREADS`, `OPENBLAS_NUM_THREADS` and `MKL_NUM_THREADS` set to "
     "the same thread count (`blas_threads` as threadpoolctl reports them). Seconds are wall "
     "time per repeat; the ratio is min over repeats, ours / scipy. Issue 15's target: <= 0.5 at "
     "12.5k and at 50k vertices with both sides on the machine's cores (2). Timings on the "
     "shared 2-core machine: a run above load 1.5 is under load.", "",
     "| mesh | n | threads ours / scipy | ours (s) | scipy (s) | ratio | max rel. eigenvalue diff "
     "| peak RSS ours / scipy | load before → after |",
     "|---|---|---|---|---|---|---|---|---|"]
for r in recs:
    ours, peer = r["flowmatch"], r["scipy"]
    name = os.path.basename(r["mesh"]) + ("" if r["subdivide"] == 0 else f", {r['subdivide']} subdivision(s)")
    target = " (target ≤ 0.5: " + ("met" if r["ratio_min_ours_over_scipy"] <= 0.5 else "not met") + ")" \
        if r["threads"] == 2 else ""
    L.append(f"| {name} | {r['vertices']:,} | {ours['threads']} / {peer['threads']} | {secs(ours['wall_s'])} "
             f"| {secs(peer['wall_s'])} | **{r['ratio_min_ours_over_scipy']:.2f}**{target} "
             f"| {r['max_rel_eigenvalue_diff']:.1e} | {ours['peak_rss_bytes'] / 1e6:.0f} MB / "
             f"{peer['peak_rss_bytes'] / 1e6:.0f} MB | {r['load_before_after'][0]:.1f} → "
             f"{r['load_before_after'][1]:.1f} |")
L += ["", "Our speed-up from a second thread (min over repeats, 1 thread / 2 threads): " + "; ".join(
    f"n = {r1['vertices']:,}: {min(r1['flowmatch']['wall_s']) / min(r2['flowmatch']['wall_s']):.2f} "
    f"(scipy {min(r1['scipy']['wall_s']) / min(r2['scipy']['wall_s']):.2f})"
    for r1 in recs for r2 in recs
    if r1["subdivide"] == r2["subdivide"] and r1["threads"] == 1 and r2["threads"] == 2) + ".", "",
      "Runs (commit, start, command):", ""]
for r in recs:
    L.append(f"- `{r.get('commit', '?')}`, {r.get('started', '?')}: `{r['command']}`")
with open(a.out, "w") as f:
    f.write("\n".join(L) + "\n")
print("wrote", a.out, file=sys.stderr)
