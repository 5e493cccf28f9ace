#!/usr/bin/env python3
"""The whole pipeline (`flowmatch match SOURCE TARGET`, nothing else given: BIM -> C -> flow) on
SCAPE pairs, with our metrics and the independent evaluator.

USAGE
  python3 scripts/match_scape_eval.py --flowmatch target/release/flowmatch \
      --data ../shared/data/scape [--evaluator ../shared/peers/eval_map.py] \
      [--start 0] [--pairs 10] [--workdir /tmp/match_scape] [--out summary.json]

For each pair (source target) of pairs_BIM71.txt: `flowmatch match S T --ground-truth identity
--out W/S_T.json` (timed). From its `metrics` object: mean geodesic error of the flow T_C, of the
initial map T0 (BIM) and of the NN conversion of the same C (our heat-method evaluator, 500
points), and the edge-stretch>5 fractions. With --evaluator, the flow map is also evaluated by
eval_map.py (exact geodesics, --max-points points, identity ground truth). Prints one line per
pair and the means; meshes are read in place, nothing is copied.
"""
import argparse, json, os, subprocess, sys, time


def metric(m, *path):
    for p in path:
        if not isinstance(m, dict) or p not in m:
            return None
        m = m[p]
    return m


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--flowmatch", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--evaluator", default=None)
    ap.add_argument("--max-points", type=int, default=300)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--workdir", default="/tmp/match_scape")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    os.makedirs(a.workdir, exist_ok=True)
    pairs = [l.split() for l in open(os.path.join(a.data, "pairs_BIM71.txt")) if l.strip()]
    pairs = pairs[a.start:a.start + a.pairs]
    rows = []
    for s, t in pairs:
        S = os.path.join(a.data, "Meshes", s + ".off")
        T = os.path.join(a.data, "Meshes", t + ".off")
        out = os.path.join(a.workdir, f"{s}_{t}.json")
        t0 = time.time()
        r = subprocess.run([a.flowmatch, "match", S, T, "--ground-truth", "identity", "--out", out],
                           capture_output=True, text=True)
        wall = time.time() - t0
        if r.returncode != 0:
            print(f"{s} {t}: match failed: {r.stderr.strip()}", file=sys.stderr)
            rows.append({"pair": [s, t], "failed": r.stderr.strip()})
            continue
        res = json.load(open(out))
        m = res["metrics"]
        row = {"pair": [s, t], "wall_s": wall, "timings_s": res["timings_s"]}
        for k in ("flow", "initial", "nn"):
            row[k] = {
                "mean": metric(m, k, "geodesic_error", "mean"),
                "curve": metric(m, k, "geodesic_error", "curve"),
                "stretch_above_5": metric(m, k, "edge_stretch", "frac_above_5"),
                "flipped": metric(m, k, "area_ratio", "frac_flipped"),
            }
        if a.evaluator:
            ev = os.path.join(a.workdir, f"{s}_{t}.eval.json")
            subprocess.run([sys.executable, a.evaluator, "--source", S, "--target", T, "--pred", out,
                            "--key", "map", "--gt", "identity", "--max-points", str(a.max_points),
                            "--out", ev], capture_output=True, text=True)
            try:
                e = json.load(open(ev))["results"]
                row["flow"]["eval_map_mean"] = list(e.values())[0]["mean"]
            except (OSError, KeyError, ValueError, IndexError):
                row["flow"]["eval_map_mean"] = None
        rows.append(row)
        f, i, n = row["flow"], row["initial"], row["nn"]
        em = f.get("eval_map_mean")
        print(f"{s} {t}: {wall:.1f}s  mean flow {f['mean']:.4f} bim {i['mean']:.4f} nn {n['mean']:.4f}"
              + (f" (eval_map flow {em:.4f})" if em is not None else "")
              + f"  stretch>5 flow {f['stretch_above_5']:.4f} bim {i['stretch_above_5']:.4f}"
              f" nn {n['stretch_above_5']:.4f}", flush=True)
    ok = [r for r in rows if "failed" not in r]
    if ok:
        def mean(k, f):
            v = [r[k][f] for r in ok if r[k].get(f) is not None]
            return sum(v) / len(v) if v else None
        summary = {k: {f: mean(k, f) for f in ("mean", "stretch_above_5", "eval_map_mean")}
                   for k in ("flow", "initial", "nn")}
        summary["pairs"] = len(ok)
        summary["failed"] = len(rows) - len(ok)
        print(json.dumps(summary, indent=1))
    if a.out:
        json.dump({"rows": rows}, open(a.out, "w"))


if __name__ == "__main__":
    main()
