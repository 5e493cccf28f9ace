#!/usr/bin/env python3
"""Refinement after the flow (issue 13, item 3) on SCAPE pairs with the ground-truth functional
map C_gt and BIM's T0: `flowmatch match S T --init BIM --fmap C_gt --options OPTS`.

USAGE
  python3 scripts/refine_cgt_eval.py --flowmatch target/release/flowmatch \
      --data ../shared/data/scape [--pairs 10] [--evaluator ../shared/peers/eval_map.py] \
      [--variants NAME=JSON ...] --workdir /tmp/refine_cgt [--md docs/results/refine.md]

Per pair: C_gt and BIM's T0 (`scripts/cgt_distorted_t0.py` for C_gt, `flowmatch bim` for T0,
both cached in WORKDIR), then one `match` per variant. Reports our metrics (heat-method geodesic
error on 500 points, edge stretch > 5 and flipped faces over all edges/faces) for T0, the flow and
the refined map, and with --evaluator the refined map by eval_map.py (exact geodesics,
--max-points points). The ground truth's own stretch/flip level is from eval_map on the identity.
"""
import argparse, json, os, subprocess, sys

DEFAULT_VARIANTS = [
    "fixed_c=" + json.dumps({"refine": {"fixed_c": True, "final_iterations": 10}}),
    "zoomout=" + json.dumps({}),
]


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(" ".join(cmd) + ": " + r.stderr.strip())
    return r


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--flowmatch", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--evaluator", default=None)
    ap.add_argument("--max-points", type=int, default=500)
    ap.add_argument("--variants", nargs="*", default=DEFAULT_VARIANTS)
    ap.add_argument("--workdir", default="/tmp/refine_cgt")
    ap.add_argument("--md", default=None)
    a = ap.parse_args()
    here = os.path.dirname(os.path.abspath(__file__))
    pairs = [l.split() for l in open(os.path.join(a.data, "pairs_BIM71.txt")) if l.strip()]
    pairs = pairs[a.start:a.start + a.pairs]
    variants = [v.split("=", 1) for v in a.variants]
    rows = []
    for s, t in pairs:
        S, T = (os.path.join(a.data, "Meshes", x + ".off") for x in (s, t))
        w = os.path.join(a.workdir, f"{s}_{t}")
        os.makedirs(w, exist_ok=True)
        if not os.path.exists(os.path.join(w, "C_gt.npy")):
            run([sys.executable, os.path.join(here, "cgt_distorted_t0.py"), "--flowmatch", a.flowmatch,
                 "--source", S, "--target", T, "--out-dir", w])
        bim = os.path.join(w, "bim.json")
        if not os.path.exists(bim):
            run([a.flowmatch, "bim", S, T, "--out", bim])
        for name, opts in variants:
            out = os.path.join(w, name + ".json")
            run([a.flowmatch, "match", S, T, "--init", bim, "--fmap", os.path.join(w, "C_gt.npy"),
                 "--ground-truth", "identity", "--options", opts, "--out", out])
            res = json.load(open(out))
            m = res["metrics"]
            row = {"pair": f"{s}->{t}", "variant": name, "refine_s": res["timings_s"].get("refine")}
            for k in ("initial", "flow", "refine"):
                if k in m:
                    row[k] = (m[k]["geodesic_error"]["mean"], m[k]["edge_stretch"]["frac_above_5"],
                              m[k]["area_ratio"]["frac_flipped"])
            if a.evaluator:
                ev = out + ".eval.json"
                run([sys.executable, a.evaluator, "--source", S, "--target", T, "--pred", out, "--key", "map",
                     "--gt", "identity", "--max-points", str(a.max_points), "--jobs", "1", "--out", ev])
                e = list(json.load(open(ev))["results"].values())[0]
                row["eval_map"] = (e["mean"], e["continuity"]["frac_edge_stretch_gt5"],
                                   e["continuity"]["frac_faces_flipped"])
            rows.append(row)
            print(json.dumps(row), flush=True)
        # the ground truth's own continuity level
        gt = os.path.join(w, "gt.json")
        if a.evaluator and not os.path.exists(gt + ".eval.json"):
            nv = int(open(S).read().split()[1]) if open(S).readline().strip().upper() == "OFF" else None
            json.dump({"map_gt": list(range(nv))}, open(gt, "w"))
            run([sys.executable, a.evaluator, "--source", S, "--target", T, "--pred", gt, "--gt", "identity",
                 "--max-points", "50", "--jobs", "1", "--out", gt + ".eval.json"])
        if a.evaluator:
            e = list(json.load(open(gt + ".eval.json"))["results"].values())[0]["continuity"]
            rows.append({"pair": f"{s}->{t}", "variant": "ground_truth",
                         "eval_map": (0.0, e["frac_edge_stretch_gt5"], e["frac_faces_flipped"])})
    json.dump(rows, open(os.path.join(a.workdir, "rows.json"), "w"))
    names = [n for n, _ in variants] + (["ground_truth"] if a.evaluator else [])
    lines = ["| variant (mean over %d pairs) | ours: T0 | flow | refined (mean / stretch>5 / flipped) | eval_map: refined (mean / stretch>5 / flipped) | refine s |" % len(pairs),
             "|---|---|---|---|---|---|"]
    def mean(xs):
        xs = [x for x in xs if x is not None]
        return sum(xs) / len(xs) if xs else None
    def fmt3(rs, key):
        if not rs or key not in rs[0]:
            return "–"
        return " / ".join("%.4f" % mean([r[key][i] for r in rs]) for i in range(3))
    for n in names:
        rs = [r for r in rows if r["variant"] == n]
        lines.append(f"| {n} | {fmt3(rs, 'initial').split(' / ')[0] if 'initial' in rs[0] else '–'} | "
                     f"{fmt3(rs, 'flow')} | {fmt3(rs, 'refine')} | {fmt3(rs, 'eval_map')} | "
                     + ("%.2f" % mean([r.get('refine_s') for r in rs]) if rs[0].get('refine_s') else "–") + " |")
    table = "\n".join(lines)
    print(table)
    if a.md:
        with open(a.md, "a") as f:
            f.write("\n" + table + "\n\nVariants: " + "; ".join(f"`{n}` = `{o}`" for n, o in variants) + "\n")


if __name__ == "__main__":
    main()
