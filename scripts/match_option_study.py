#!/usr/bin/env python3
"""Match option study (issue 13): `flowmatch match S T --ground-truth GT --options JSON` under
several named option sets on the benchmark sets of `quality_report.py`, compared by flowmatch's own
per-stage metrics (`metrics.*` of the match JSON: heat-method geodesic error on 500 points,
edge stretch, `area_ratio.frac_flipped`), with the refinement runs of `objective.refine`.

USAGE
  python3 scripts/match_option_study.py --flowmatch target/release/flowmatch --data ../shared/data \
      --sets faust5,tosca16,scape71 --pairs 6 --work /tmp/study \
      --configs 'mu1={}' 'mu0={"refine": {"dirichlet": 0}}' --out docs/results/refine_dirichlet.md
  (--only 'mesh069->mesh024' ...: just those pairs, after --pairs/--limit)
  (--render-only: rewrite the page from the runs in --work)

A run is cached in WORK/CONFIG/SET/PAIR/match.json (with match.meta.json: binary sha256, load,
seconds) and reused when the binary and the options are unchanged. The page gives per set and
configuration the mean final error, flipped faces and stretch>5, then per pair, and the command.
"""
import argparse, hashlib, json, os, shlex, statistics, subprocess, sys, time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import quality_report as q  # noqa: E402  (set definitions and metric extraction)

ap = argparse.ArgumentParser()
ap.add_argument("--flowmatch", required=True)
ap.add_argument("--data", required=True)
ap.add_argument("--sets", default="faust5,tosca16")
ap.add_argument("--pairs", type=int, default=0, help="first N pairs of each set (0 = all)")
ap.add_argument("--limit", nargs="*", default=[], help="SET=N: first N pairs of that set (over --pairs)")
ap.add_argument("--only", nargs="*", default=[], help="run only these pairs (SOURCE->TARGET names, any set)")
ap.add_argument("--configs", nargs="+", required=True, help="'LABEL=options JSON' per configuration")
ap.add_argument("--k", type=int, default=150)
ap.add_argument("--jobs", type=int, default=1, help="pairs run at once")
ap.add_argument("--work", required=True)
ap.add_argument("--out", required=True)
ap.add_argument("--render-only", action="store_true")
a = ap.parse_args()
CONFIGS = [(c.split("=", 1)[0], c.split("=", 1)[1]) for c in a.configs]
for label, js in CONFIGS:
    try:
        json.loads(js)
    except json.JSONDecodeError as e:
        sys.exit(f"config {label}: options are not JSON: {e}")
sets = q.make_sets(argparse.Namespace(data=a.data, workdir=a.work), a.sets.split(","))
limits = {x.split("=", 1)[0]: int(x.split("=", 1)[1]) for x in a.limit}
sets = {s: ps[:limits.get(s, a.pairs) or len(ps)] for s, ps in sets.items()}
if a.only:
    sets = {s: [p for p in ps if p["name"] in a.only] for s, ps in sets.items()}
    unknown = set(a.only) - {p["name"] for ps in sets.values() for p in ps}
    if unknown:
        sys.exit(f"--only: no such pair in the sets: {sorted(unknown)}")
binary_sha = q.sha256(a.flowmatch) if os.path.exists(a.flowmatch) else None


def run_pair(label, opts, set_name, p):
    w = os.path.join(a.work, label, set_name, p["name"].replace("->", "__"))
    os.makedirs(w, exist_ok=True)
    out, meta_path = os.path.join(w, "match.json"), os.path.join(w, "match.meta.json")
    key = q.key_of([binary_sha, opts, p["source"], p["target"], a.k])
    meta = json.load(open(meta_path)) if os.path.exists(meta_path) else {}
    if not a.render_only and (meta.get("key") != key or not os.path.exists(out)):
        gt = ":".join(p["gt"]["vts"]) if "vts" in p["gt"] else "identity"
        cmd = [a.flowmatch, "match", p["source"], p["target"], "--k", str(a.k), "--ground-truth", gt,
               "--out", out] + (["--options", opts] if json.loads(opts) else [])
        load, t = q.loadavg(), time.time()
        r = subprocess.run(cmd, capture_output=True, text=True)
        meta = {"key": key, "binary_sha256": binary_sha, "load_start": load, "when": q.now(),
                "seconds": round(time.time() - t, 1), "rc": r.returncode, "stderr": r.stderr[-400:]}
        json.dump(meta, open(meta_path, "w"))
    if not os.path.exists(out) or meta.get("rc", 0) != 0:
        return {"pair": p["name"], "error": meta.get("stderr", "not run")}
    res = json.load(open(out))
    own = q.own_metrics(res)
    cands = q.dig(res, ("objective", "refine", "candidates")) or []
    final = own.get("refine") or own.get("flow")
    return {"pair": p["name"], "t0": own.get("initial", {}).get("mean"), "flow": own.get("flow", {}).get("mean"),
            "final": final, "load": meta.get("load_start"), "binary": meta.get("binary_sha256"),
            "runs": ", ".join(f"{c['start']}{'' if c.get('fmap_candidate') is None else c['fmap_candidate']}"
                              f" {c['energy']:.3g}" + ("" if c.get("isometry") is None else f" ({c['isometry']:.4f})")
                              for c in cands),
            "fmaps": ", ".join(f"{c['origin']}{'' if c.get('orient_weight') is None else ' ' + str(c['orient_weight'])}"
                               f" {c['zoomout_energy']:.3g}" + ("" if c.get("isometry") is None else f" ({c['isometry']:.4f})")
                               for c in q.dig(res, ("functional_map", "candidates")) or []),
            "chosen": q.dig(res, ("functional_map", "chosen"))}


def f4(x):
    return "–" if x is None else f"{x:.4f}"


from concurrent.futures import ThreadPoolExecutor  # noqa: E402
with ThreadPoolExecutor(max_workers=max(1, a.jobs)) as pool:
    futures = {(label, s): [pool.submit(run_pair, label, opts, s, p) for p in ps]
               for label, opts in CONFIGS for s, ps in sets.items()}
    rows = {key: [f.result() for f in fs] for key, fs in futures.items()}
lines = ["# Match option study (issue 13)", "",
         "Written by `scripts/match_option_study.py`; do not edit by hand. Figures are flowmatch's own "
         "metrics of the final map (heat-method geodesic error / sqrt(target area) on 500 points, "
         "`area_ratio.frac_flipped`, `edge_stretch.frac_above_5`), means over the pairs that ran.", "",
         "- Command: `python3 scripts/match_option_study.py " + " ".join(
             shlex.quote(q.repo_relative(x)) for x in sys.argv[1:]) + "`",
         f"- Binary sha256 `{(binary_sha or 'unknown')[:12]}`; k = {a.k}; configurations: " +
         "; ".join(f"`{lbl}` = `{js}`" for lbl, js in CONFIGS), ""]
loads = [r["load"][0] for rs in rows.values() for r in rs if r.get("load")]
if loads:
    lines.append(f"- Load average (1 min) at the runs' starts: {min(loads):.1f}–{max(loads):.1f} (no timing here)")
lines += ["", "| set | config | pairs | mean final | flipped faces | stretch>5 |", "|---|---|---|---|---|---|"]
for (label, s), rs in rows.items():
    ok = [r for r in rs if "final" in r]
    m = lambda key: statistics.mean(r["final"][key] for r in ok) if ok else None
    lines.append(f"| {s} | {label} | {len(ok)}/{len(rs)} | {f4(m('mean'))} | {f4(m('flipped'))} | {f4(m('stretch5'))} |")
for s in sets:
    lines += ["", f"## {s}", "", "| pair | " + " | ".join(f"{lbl} final / flipped" for lbl, _ in CONFIGS) + " |",
              "|---|" + "---|" * len(CONFIGS)]
    for i, p in enumerate(sets[s]):
        cells = []
        for lbl, _ in CONFIGS:
            r = rows[(lbl, s)][i]
            cells.append(f"{f4(r['final']['mean'])} / {f4(r['final']['flipped'])}" if "final" in r else "failed")
        lines.append(f"| {p['name']} | " + " | ".join(cells) + " |")
    lines += ["", "Functional-map candidates (origin, orientation weight, ZoomOut energy, metric distortion) "
              "and refinement runs (start, functional-map candidate, energy under the chosen C, metric "
              "distortion), per configuration:", ""]
    for lbl, _ in CONFIGS:
        for r in rows[(lbl, s)]:
            if "runs" in r:
                lines.append(f"- {lbl} {r['pair']}: chosen {r['chosen']}; C: {r['fmaps']}; refine: {r['runs']}")
os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
open(a.out, "w").write("\n".join(lines) + "\n")
print(a.out)
