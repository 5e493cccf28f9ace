#!/usr/bin/env python3
"""BIM on TOSCA (the independently remeshed ~5k-vertex set of Ren et al. 2018), evaluated with the
independent evaluator on the dense ground truth of `vtx_5k/corres/*.vts`.

USAGE
  python3 scripts/bim_tosca_eval.py --flowmatch target/release/flowmatch \
      --data ../shared/data/tosca-5k --evaluator ../shared/peers/eval_map.py \
      --reference ../shared/data/bim-reference-curves/tosca-direct.csv \
      [--per-class 3] [--max-points 300] [--workdir /tmp/bim_tosca] [--out summary.json] \
      [--guide descriptors|none]

Pairs: the first --per-class pairs of each class in test_pairs.txt (file order). For each pair
`flowmatch bim SOURCE TARGET --out map.json --guide G` (timed), then eval_map.py with
`--gt-vts A.vts B.vts --gt-sym B.sym.vts` on --max-points of the ground-truth points. Prints the
mean cumulative curves at 0.05 / 0.1 / 0.25 (direct and allowing flips) per class and overall,
beside the published BIM curve. The published curve was measured on the full-resolution TOSCA
meshes and the benchmark's sparse points, so it is indicative only. Meshes are read in place.
"""
import argparse, json, os, subprocess, sys, time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bim_scape_eval import common_args, frac_at, mean_of, read_reference, ref_at, summ  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    common_args(ap, "/tmp/bim_tosca")
    ap.add_argument("--per-class", type=int, default=3)
    ap.add_argument("--max-points", type=int, default=300)
    ap.add_argument("--guide", default="descriptors")
    a = ap.parse_args()
    os.makedirs(a.workdir, exist_ok=True)
    vtx = os.path.join(a.data, "vtx_5k")
    pairs, seen = [], {}
    for l in open(os.path.join(a.data, "test_pairs.txt")):
        t = l.split()
        if len(t) != 2:
            continue
        cls = t[0].rstrip("0123456789")
        if seen.get(cls, 0) < a.per_class:
            seen[cls] = seen.get(cls, 0) + 1
            pairs.append((cls, t[0], t[1]))
    rows = []
    for cls, s, t in pairs:
        S, T = os.path.join(vtx, s + ".off"), os.path.join(vtx, t + ".off")
        mp = os.path.join(a.workdir, f"{s}_{t}.json")
        t0 = time.time()
        r = subprocess.run([a.flowmatch, "bim", S, T, "--out", mp, "--guide", a.guide],
                           capture_output=True, text=True)
        dt = time.time() - t0
        if r.returncode != 0:
            print(f"{s} {t}: bim failed: {r.stderr.strip()}", file=sys.stderr)
            rows.append({"class": cls, "pair": [s, t], "failed": r.stderr.strip()})
            continue
        info = json.loads(r.stdout)
        mo = os.path.join(a.workdir, f"{s}_{t}_eval.json")
        c = os.path.join(vtx, "corres")
        e = subprocess.run([sys.executable, a.evaluator, "--source", S, "--target", T, "--pred", mp,
                            "--gt-vts", os.path.join(c, s + ".vts"), os.path.join(c, t + ".vts"),
                            "--gt-sym", os.path.join(c, t + ".sym.vts"),
                            "--max-points", str(a.max_points), "--jobs", "2", "--out", mo],
                           capture_output=True, text=True)
        if e.returncode != 0:
            print(f"{s} {t}: evaluator failed: {e.stderr.strip()}", file=sys.stderr)
            continue
        res = {"class": cls, "pair": [s, t], "bim_s": dt, "eval": json.load(open(mo)),
               "guide_switched": info.get("guide_switched"), "flipped_faces": info.get("flipped_faces")}
        rows.append(res)
        print(f"{s} {t}: {dt:.1f}s {summ(res['eval'])} switched {res['guide_switched']}", flush=True)
    ref = read_reference(a.reference)
    ok = [r for r in rows if "eval" in r]

    def curve(rs, sym=False):
        return {str(tt): 100 * sum(frac_at(r["eval"], tt, sym) for r in rs) / len(rs)
                for tt in (0.05, 0.1, 0.25)} if rs else {}

    summary = {"pairs_attempted": len(rows), "pairs_evaluated": len(ok),
               "reference_blended_percent": {str(k): ref_at(ref, k) for k in (0.05, 0.1, 0.25)},
               "percent": curve(ok), "percent_allowing_flips": curve(ok, True),
               "mean_error": sum(mean_of(r["eval"]) for r in ok) / max(len(ok), 1),
               "bim_seconds_mean": sum(r["bim_s"] for r in ok) / max(len(ok), 1),
               "per_class": {}}
    for cls in sorted({r["class"] for r in ok}):
        rs = [r for r in ok if r["class"] == cls]
        summary["per_class"][cls] = {"pairs": len(rs), "percent": curve(rs),
                                     "percent_allowing_flips": curve(rs, True),
                                     "mean_error": sum(mean_of(r["eval"]) for r in rs) / len(rs)}
    print(json.dumps(summary, indent=2))
    if a.out:
        json.dump({"summary": summary, "rows": rows}, open(a.out, "w"), indent=1)


if __name__ == "__main__":
    main()
