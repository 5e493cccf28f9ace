#!/usr/bin/env python3
"""Stage times and peak memory of a whole match against n (issue 15): docs/pipeline-scaling.md.

Runs `flowmatch bench pipeline SOURCE TARGET --identity --subdivide N` for each N given (SCAPE
mesh000 -> mesh037: N = 0, 1, 2 are 12.5k, 50k, 200k vertices), saving each JSON object as
DIR/sub{N}.json, then writes the page from every DIR/sub*.json present (so sizes can be run at
different times: `--render-only` writes the page without running anything). pyFM's pipeline runs
in the same invocation for the sizes listed in --peer-sizes (it takes minutes above 12.5k).

USAGE
  python3 scripts/pipeline_table.py --bin target/release/flowmatch \
      --source ../shared/data/scape/Meshes/mesh000.off --target ../shared/data/scape/Meshes/mesh037.off \
      --subdivide 0 1 --peer-sizes 0 --cached-sizes 0 --dir docs/results/pipeline --out docs/pipeline-scaling.md
"""
import argparse, glob, json, os, shlex, subprocess, sys, time

ap = argparse.ArgumentParser()
ap.add_argument("--bin", default="target/release/flowmatch")
ap.add_argument("--source", default="../shared/data/scape/Meshes/mesh000.off")
ap.add_argument("--target", default="../shared/data/scape/Meshes/mesh037.off")
ap.add_argument("--subdivide", type=int, nargs="*", default=[0, 1])
ap.add_argument("--peer-sizes", type=int, nargs="*", default=[0], help="subdivision levels run with pyFM")
ap.add_argument("--cached-sizes", type=int, nargs="*", default=[0], help="levels also run a second, cached job")
ap.add_argument("--peer", default="../shared/peers/pyfm_baseline.py")
ap.add_argument("--dir", default="docs/results/pipeline")
ap.add_argument("--out", default="docs/pipeline-scaling.md")
ap.add_argument("--render-only", action="store_true")
a = ap.parse_args()

os.makedirs(a.dir, exist_ok=True)
if not a.render_only:
    for n in a.subdivide:
        cmd = [a.bin, "bench", "pipeline", a.source, a.target, "--identity", "--subdivide", str(n)]
        cmd += ["--peer", a.peer] if n in a.peer_sizes else ["--no-peer"]
        if n in a.cached_sizes:
            cmd.append("--cached")
        load_before = os.getloadavg()[0]
        started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        rec = json.loads(out)
        # the binary as `flowmatch` (no machine path in the page)
        rec["command"] = " ".join(shlex.quote(c) for c in ["flowmatch"] + cmd[1:])
        rec["started"] = started
        rec["load_before_after"] = [load_before, os.getloadavg()[0]]
        rec["commit"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                       text=True).stdout.strip()
        with open(os.path.join(a.dir, f"sub{n}.json"), "w") as f:
            json.dump(rec, f, indent=1)
        print(f"subdivide {n}: {rec['cold']['wall_s']:.1f} s", file=sys.stderr)

recs = []
for p in sorted(glob.glob(os.path.join(a.dir, "sub*.json"))):
    with open(p) as f:
        recs.append(json.load(f))
recs.sort(key=lambda r: r["subdivide"])
if not recs:
    sys.exit("no runs in " + a.dir)

stages = []
for r in recs:
    for s in r["cold"]["stages"]:
        if s["stage"] not in stages:
            stages.append(s["stage"])

def mib(b):
    return "–" if b is None else f"{b / 2**20:.0f}"

L = ["# Stage times and peak memory against n", "",
     "Written by `scripts/pipeline_table.py` (command below; each size's JSON in "
     f"`{a.dir}/`). One `flowmatch match` job with default options (k = 150, 50 Hodge fields), SCAPE "
     "mesh000 -> mesh037 subdivided 0, 1, 2 times (identity ground truth), stage by stage as "
     "`flowmatch bench pipeline` reports them: seconds between the job's stage changes and the "
     "stage's own peak resident memory (the high-water mark reset at each stage change). The "
     "stage `descriptors` includes the descriptor fits and the ZoomOut refinements of the "
     "candidate functional maps (`timings_s.zoomout`, `zoomout_t0`). pyFM's pipeline "
     "(`pyfm_baseline.py --zoomout`: eigenbases, descriptors, fit, ZoomOut 30 -> 150) runs in the "
     "same invocation where listed. Timings on the shared 2-core machine: the load average "
     "before/after each run is given, runs above 1.5 are under load.", "",
     "Meshes above 20,000 vertices run coarse-to-fine by default (job option `multiresolution`, "
     "`pipeline::multires`): both are simplified to about 12,500 vertices, the stages run on the "
     "coarse pair and every map is lifted back to every vertex; `timings_s.simplify` and "
     "`multiresolution_lift` are those steps (simplification precedes the first stage mark, the "
     "lift is inside `refine`). The job runs without a ground truth, as a user's does (its "
     "metrics stage measures distortion only); the final map's mean geodesic error is measured "
     "after it by the same evaluator, untimed (`evaluation_s` in the JSON). The error is over the "
     "vertices with a ground truth: after subdivision of SCAPE's meshes only the original "
     "vertices (their triangulations differ, so the edge midpoints do not correspond; `bench "
     "pipeline --identity`). Subdivision does not move the surface, so the subdivided job's map "
     "at the original vertices is also a map between the original meshes: the row 'on the "
     "original 12.5k meshes' measures it there, with the 12.5k job's evaluator, points and "
     "meshes (the heat method's own error differs between resolutions).", "",
     "| stage | " + " | ".join(f"n = {r['vertices'][0]:,}" for r in recs) + " |",
     "|---|" + "---|" * len(recs)]
for st in stages:
    cells = []
    for r in recs:
        s = next((x for x in r["cold"]["stages"] if x["stage"] == st), None)
        cells.append("–" if s is None else f"{s['seconds']:.2f} s, {mib(s['peak_rss_bytes'])} MiB")
    L.append(f"| {st} | " + " | ".join(cells) + " |")
L.append("| **total** | " + " | ".join(f"**{r['cold']['wall_s']:.1f} s**" for r in recs) + " |")
L.append("| mean geodesic error (refined map) | " + " | ".join(
    "–" if r["cold"].get("mean_error") is None else f"{r['cold']['mean_error']:.4f}" for r in recs) + " |")
L.append("| error measured on | " + " | ".join(r.get("error_on", "all vertices") for r in recs) + " |")
L.append("| same, on the original 12.5k meshes | " + " | ".join(
    "–" if r["cold"].get("mean_error_on_original_meshes") is None
    else f"{r['cold']['mean_error_on_original_meshes']:.4f}" for r in recs) + " |")
L.append("| stages ran on (vertices, source / target) | " + " | ".join(
    "full resolution" if not r["cold"].get("multiresolution") else
    f"{r['cold']['multiresolution']['source_vertices']:,} / {r['cold']['multiresolution']['target_vertices']:,}"
    for r in recs) + " |")
L.append("| peak RSS of the job | " + " | ".join(
    mib(max((s["peak_rss_bytes"] or 0) for s in r["cold"]["stages"])) + " MiB" for r in recs) + " |")
L.append("| second job, bases and field set kept | " + " | ".join(
    "–" if not r.get("cached") else f"{r['cached']['wall_s']:.1f} s" for r in recs) + " |")
L.append("| pyFM pipeline (peak RSS) | " + " | ".join(
    "–" if not r.get("pyfm") else f"{r['pyfm']['wall_s']:.1f} s ({mib(r['pyfm']['peak_rss_bytes'])} MiB)"
    for r in recs) + " |")
L.append("| ours / pyFM: cold, second job | " + " | ".join(
    "–" if r.get("ratio_cold_over_pyfm") is None else
    f"{r['ratio_cold_over_pyfm']:.2f}, " + ("–" if r.get("ratio_cached_over_pyfm") is None
                                            else f"{r['ratio_cached_over_pyfm']:.2f}")
    for r in recs) + " |")
L.append("| load average before → after | " + " | ".join(
    f"{r['load_before_after'][0]:.1f} → {r['load_before_after'][1]:.1f}" for r in recs) + " |")
# issue 15's targets, from the records present
by_n = {r["subdivide"]: r for r in recs}
checks = []
if 0 in by_n and by_n[0].get("ratio_cold_over_pyfm") is not None:
    r = by_n[0]
    checks.append(f"12.5k pair, ours / pyFM cold: {r['ratio_cold_over_pyfm']:.2f} (target ≤ 0.33: "
                  f"{'met' if r['ratio_cold_over_pyfm'] <= 1 / 3 else 'not met'})")
    if r.get("ratio_cached_over_pyfm") is not None:
        checks.append(f"12.5k pair, second job / pyFM: {r['ratio_cached_over_pyfm']:.2f} (target ≤ 0.17: "
                      f"{'met' if r['ratio_cached_over_pyfm'] <= 1 / 6 else 'not met'})")
if 2 in by_n:
    r = by_n[2]
    peak = max((s["peak_rss_bytes"] or 0) for s in r["cold"]["stages"]) / 2**30
    checks.append(f"200k pair: {r['cold']['wall_s']:.1f} s (target < 60 s: "
                  f"{'met' if r['cold']['wall_s'] < 60 else 'not met'}), peak {peak:.2f} GiB (target < 4: "
                  f"{'met' if peak < 4 else 'not met'})")
    e2 = r["cold"].get("mean_error_on_original_meshes")
    e0 = by_n.get(0, {}).get("cold", {}).get("mean_error")
    if e2 is not None and e0 is not None:
        checks.append(f"200k map's mean error on the original meshes' vertices {e2:.4f} against "
                      f"{e0:.4f} for the 12.5k job (same evaluator, meshes and points; target: no worse: "
                      f"{'met' if e2 <= e0 else 'not met'})")
if checks:
    L += ["", "Issue 15's targets on these runs (load average in the table: a run above 1.5 is under load):", ""]
    L += ["- " + c for c in checks]
L += ["", "Runs (commit, start, command):", ""]
for r in recs:
    L.append(f"- n = {r['vertices'][0]:,}: `{r.get('commit', '?')}`, {r.get('started', '?')}: `{r['command']}`")
L += ["", "Our timings_s of each cold run (the pipeline's own stage clocks):", ""]
for r in recs:
    t = r["cold"]["timings_s"]
    L.append(f"- n = {r['vertices'][0]:,}: " + ", ".join(f"{k} {v:.2f}" for k, v in sorted(t.items())
                                                         if isinstance(v, (int, float))))
with open(a.out, "w") as f:
    f.write("\n".join(L) + "\n")
print("wrote", a.out, file=sys.stderr)
