#!/usr/bin/env python3
"""Folds and tears of the final map (issue 13, item 4): `flowmatch match S T` with nothing else
given, on the tuning and checking pairs of the untangler, for one or more binaries, measured by
our per-stage metrics and by the independent evaluator; pyFM's ZoomOut on the TOSCA pairs.

USAGE
  python3 scripts/untangle_eval.py --data ../shared/data --evaluator ../shared/peers/eval_map.py \
      --bin NAME=PATH [--bin NAME=PATH ...] [--set tuning|checking|both] \
      [--geodesic heat|exact] [--max-points 500] [--pyfm ../shared/peers/pyfm_baseline.py] \
      [--workdir /tmp/untangle_eval] [--md docs/results/untangle.md]

Pairs (constants of `flow::untangle` and `refine` were chosen on the tuning set only):
  tuning:   SCAPE pairs 1-5 of pairs_BIM71.txt, TOSCA-5k cat0 -> cat1;
  checking: SCAPE pairs 6-15 of pairs_BIM71.txt, TOSCA-5k dog0 -> dog1 and horse0 -> horse1.
Per pair and binary: `match S T --ground-truth GT --out W/NAME/S_T.json` (wall time, `uptime`
load before the run), then eval_map.py on its final map (`--key map`, `--geodesic`,
`--max-points`; stretch>5 and flipped faces are over all edges / faces). From our result:
`metrics.{initial,flow,refine}.area_ratio.frac_flipped` and `edge_stretch.frac_above_5`.
Results (and pyFM runs) are cached in WORKDIR: delete a file to rerun it. Rows go to
WORKDIR/rows.json; the tables to stdout and, with --md, to that file (overwritten).
"""
import argparse, json, os, subprocess, sys, time

SETS = {
    "tuning": [("scape", i) for i in range(0, 5)] + [("tosca-5k", ("cat0", "cat1"))],
    "checking": [("scape", i) for i in range(5, 15)]
    + [("tosca-5k", ("dog0", "dog1")), ("tosca-5k", ("horse0", "horse1"))],
}


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(" ".join(cmd) + ": " + r.stderr.strip()[-2000:])
    return r


def load():
    return open("/proc/loadavg").read().split()[0]


def pair_files(data, dataset, p):
    if dataset == "scape":
        lines = [l.split() for l in open(os.path.join(data, "scape", "pairs_BIM71.txt")) if l.strip()]
        s, t = lines[p]
        mesh = lambda x: os.path.join(data, "scape", "Meshes", x + ".off")
        return s, t, mesh(s), mesh(t), ["identity"], ["--gt", "identity"]
    s, t = p
    d = os.path.join(data, dataset, "vtx_5k")
    c = os.path.join(d, "corres")
    sv, tv, ts = (os.path.join(c, x) for x in (s + ".vts", t + ".vts", t + ".sym.vts"))
    return (s, t, os.path.join(d, s + ".off"), os.path.join(d, t + ".off"),
            [f"{sv}:{tv}:{ts}"], ["--gt-vts", sv, tv, "--gt-sym", ts])


def evaluate(a, S, T, pred, key, gt_eval, out):
    if not os.path.exists(out):
        run([sys.executable, a.evaluator, "--source", S, "--target", T, "--pred", pred, "--key", key,
             *gt_eval, "--geodesic", a.geodesic, "--max-points", str(a.max_points), "--jobs", "1",
             "--out", out])
    e = list(json.load(open(out))["results"].values())[0]
    c = e["continuity"]
    return {"mean": e["mean"], "stretch5": c["frac_edge_stretch_gt5"], "flipped": c["frac_faces_flipped"]}


def ours(m, stage):
    if stage not in m:
        return None
    return {"mean": m[stage].get("geodesic_error", {}).get("mean"),
            "stretch5": m[stage]["edge_stretch"]["frac_above_5"],
            "flipped": m[stage]["area_ratio"]["frac_flipped"]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--evaluator", required=True)
    ap.add_argument("--bin", action="append", required=True, help="NAME=PATH of a flowmatch binary")
    ap.add_argument("--options", action="append", default=[],
                    help="NAME=JSON: `match --options JSON` for the binary NAME")
    ap.add_argument("--set", default="both", choices=["tuning", "checking", "both"])
    ap.add_argument("--geodesic", default="heat", choices=["heat", "exact"])
    ap.add_argument("--max-points", type=int, default=500)
    ap.add_argument("--pyfm", default=None)
    ap.add_argument("--workdir", default="/tmp/untangle_eval")
    ap.add_argument("--md", default=None)
    a = ap.parse_args()
    bins = [b.split("=", 1) for b in a.bin]
    options = dict(o.split("=", 1) for o in a.options)
    sets = ["tuning", "checking"] if a.set == "both" else [a.set]
    rows = []
    for set_name in sets:
        for dataset, p in SETS[set_name]:
            s, t, S, T, gt_match, gt_eval = pair_files(a.data, dataset, p)
            for name, path in bins:
                w = os.path.join(a.workdir, name)
                os.makedirs(w, exist_ok=True)
                out = os.path.join(w, f"{s}_{t}.json")
                wall, ld = None, None
                if not os.path.exists(out):
                    ld = load()
                    t0 = time.time()
                    extra = ["--options", options[name]] if name in options else []
                    run([path, "match", S, T, "--ground-truth", *gt_match, *extra, "--out", out])
                    wall = time.time() - t0
                    json.dump({"wall_s": wall, "load": ld}, open(out + ".time.json", "w"))
                elif os.path.exists(out + ".time.json"):
                    tm = json.load(open(out + ".time.json"))
                    wall, ld = tm["wall_s"], tm["load"]
                res = json.load(open(out))
                m = res["metrics"]
                row = {"set": set_name, "dataset": dataset, "pair": f"{s}->{t}", "method": name,
                       "wall_s": wall, "load": ld,
                       "eval_map": evaluate(a, S, T, out, "map", gt_eval, out + f".{a.geodesic}.eval.json")}
                for stage in ("initial", "flow", "refine"):
                    row[stage] = ours(m, stage)
                rows.append(row)
                print(json.dumps(row), flush=True)
            if a.pyfm and dataset != "scape":
                w = os.path.join(a.workdir, "pyfm_zoomout")
                os.makedirs(w, exist_ok=True)
                out = os.path.join(w, f"{s}_{t}.json")
                if not os.path.exists(out):
                    run([sys.executable, a.pyfm, S, T, "--k", "150", "--zoomout", "--out", out])
                rows.append({"set": set_name, "dataset": dataset, "pair": f"{s}->{t}",
                             "method": "pyFM ZoomOut",
                             "eval_map": evaluate(a, S, T, out, "map_zoomout", gt_eval,
                                                  out + f".{a.geodesic}.eval.json")})
                print(json.dumps(rows[-1]), flush=True)
    json.dump(rows, open(os.path.join(a.workdir, "rows.json"), "w"), indent=1)
    md = [table(rows, set_name, a) for set_name in sets]
    text = "\n\n".join(md)
    print(text)
    if a.md:
        write_md(a, text)


def fmt(x, f="%.4f"):
    return "–" if x is None else f % x


def table(rows, set_name, a):
    rs = [r for r in rows if r["set"] == set_name]
    methods = list(dict.fromkeys(r["method"] for r in rs))
    lines = [f"**{set_name} set**: eval_map ({a.geodesic} geodesics, {a.max_points} points) of the final "
             "map, and our flipped-face fraction per stage (T0 / after the flow and its untangling / final)",
             "",
             "| data | method | pairs | mean error | stretch>5 | flipped | ours flipped: T0 / flow / final | wall s (load) |",
             "|---|---|---|---|---|---|---|---|"]
    for dataset in dict.fromkeys(r["dataset"] for r in rs):
        for meth in methods:
            g = [r for r in rs if r["dataset"] == dataset and r["method"] == meth]
            if not g:
                continue
            avg = lambda f: sum(f(r) for r in g) / len(g)
            e = {k: avg(lambda r: r["eval_map"][k]) for k in ("mean", "stretch5", "flipped")}
            st = []
            for stage in ("initial", "flow", "refine"):
                v = [r[stage]["flipped"] for r in g if r.get(stage)]
                st.append(fmt(sum(v) / len(v) * 100, "%.2f%%") if v else "–")
            walls = [r["wall_s"] for r in g if r.get("wall_s")]
            loads = [float(r["load"]) for r in g if r.get("load")]
            wl = (f"{sum(walls) / len(walls):.1f} ({min(loads):.1f}–{max(loads):.1f})" if walls and loads
                  else "–")
            lines.append(f"| {dataset} | {meth} | {len(g)} | {e['mean']:.4f} | {e['stretch5']:.4f} | "
                         f"{e['flipped'] * 100:.2f}% | {' / '.join(st)} | {wl} |")
    lines += ["", "Per pair (eval_map mean / stretch>5 / flipped):", "",
              "| pair | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for pair in dict.fromkeys(r["pair"] for r in rs):
        cells = []
        for meth in methods:
            g = [r for r in rs if r["pair"] == pair and r["method"] == meth]
            cells.append(" / ".join([f"{g[0]['eval_map']['mean']:.4f}", f"{g[0]['eval_map']['stretch5']:.4f}",
                                     f"{g[0]['eval_map']['flipped'] * 100:.2f}%"]) if g else "–")
        lines.append(f"| {pair} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_md(a, text):
    cmd = "python3 scripts/untangle_eval.py " + " ".join(
        x if " " not in x and '"' not in x else "'" + x + "'" for x in sys.argv[1:])
    head = f"""# Folds and tears of the final map (issue 13, item 4)

Generated by `{cmd}`; do not edit by hand.

`flowmatch match S T --ground-truth GT` with nothing else given (descriptor C, guided BIM T0,
flow with the vertex-interpolated field and the barrier untangler of `src/flow/untangle.rs`,
refinement `src/refine/` with the same untangler as its last step). "flipped" is eval_map's
`frac_faces_flipped` (image triangle against the target's vertex normals), "stretch>5" its
`frac_edge_stretch_gt5`; both over all faces / edges. "ours flipped" is the result's
`metrics.{{initial,flow,refine}}.area_ratio.frac_flipped` (the test of
`metrics::quality::orientation`, target face normals).

**Tuning / checking split.** The untangler's constants (margin 0.5, passes, dilation schedule)
and the refine stage's untangling budget were chosen on the tuning set only (SCAPE pairs 1-5 of
pairs_BIM71.txt, TOSCA-5k cat0 -> cat1); the checking set (SCAPE pairs 6-15, TOSCA-5k
dog0 -> dog1, horse0 -> horse1) was run once with those constants.

"""
    with open(a.md, "w") as f:
        f.write(head + text + "\n")


if __name__ == "__main__":
    main()
