#!/usr/bin/env python3
"""BIM on the SCAPE pairs of the Princeton benchmark, evaluated with the independent evaluator.

USAGE
  python3 scripts/bim_scape_eval.py --flowmatch target/release/flowmatch \
      --data ../shared/data/scape --evaluator ../shared/peers/eval_map.py \
      --reference ../shared/data/bim-reference-curves/scape-direct.csv \
      [--pairs 10] [--workdir /tmp/bim_scape] [--out summary.json] [--guide descriptors|none|DIR]

For each pair (source target) of pairs_BIM71.txt: `flowmatch bim SOURCE TARGET --out map.json`
(timed), then eval_map.py twice: on the 36 landmarks of Corrs/1.pid (read as 0-based vertex ids;
written 1-based to a .vts file; symmetric ground truth from Corrs/1.sym.info) and on all
vertices (--gt identity, the evaluator's fixed 2000-point subset). Prints the mean cumulative
curves at 0.05 / 0.1 / 0.25 beside the published BIM curve (method `Blended`, percent).
Meshes are read in place; nothing is copied.
"""
import argparse, json, os, subprocess, sys, time, csv


def common_args(ap, workdir):
    """Arguments shared with bim_tosca_eval.py."""
    ap.add_argument("--flowmatch", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--evaluator", required=True)
    ap.add_argument("--reference", required=True)
    ap.add_argument("--workdir", default=workdir)
    ap.add_argument("--out", default=None)


def read_reference(path):
    """The published `Blended` curve: {threshold: percent}."""
    return {float(r["threshold"]): float(r["fraction"])
            for r in csv.DictReader(open(path)) if r["method"] == "Blended"}


def main():
    ap = argparse.ArgumentParser()
    common_args(ap, "/tmp/bim_scape")
    ap.add_argument("--pairs", type=int, default=71)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--max-points", type=int, default=2000, help="evaluator subset on all vertices")
    ap.add_argument("--options", default=None, help="BIM options JSON passed to flowmatch bim")
    ap.add_argument("--guide", default="descriptors",
                    help="flowmatch bim --guide: descriptors (default), none, or a directory "
                         "holding SOURCE_TARGET.txt vertex maps (e.g. NN maps of earlier runs)")
    a = ap.parse_args()
    os.makedirs(a.workdir, exist_ok=True)
    pairs = [l.split() for l in open(os.path.join(a.data, "pairs_BIM71.txt")) if l.strip()]
    pairs = pairs[a.start:a.start + a.pairs]
    lm = [int(l.split()[0]) for l in open(os.path.join(a.data, "Corrs/1.pid")) if l.strip()]
    sym = list(range(len(lm)))
    for l in open(os.path.join(a.data, "Corrs/1.sym.info")):
        t = l.split()
        if len(t) == 2:
            i, j = int(t[0]), int(t[1])
            sym[i], sym[j] = j, i
    vts = os.path.join(a.workdir, "landmarks.vts")
    with open(vts, "w") as f:
        f.write("".join(f"{v + 1}\n" for v in lm))
    svts = os.path.join(a.workdir, "landmarks.sym.vts")
    with open(svts, "w") as f:
        f.write("".join(f"{lm[sym[j]] + 1}\n" for j in range(len(lm))))
    rows = []
    for s, t in pairs:
        S = os.path.join(a.data, "Meshes", s + ".off")
        T = os.path.join(a.data, "Meshes", t + ".off")
        mp = os.path.join(a.workdir, f"{s}_{t}.json")
        t0 = time.time()
        guide = a.guide if a.guide in ("descriptors", "none") else os.path.join(a.guide, f"{s}_{t}.txt")
        cmd = [a.flowmatch, "bim", S, T, "--out", mp, "--guide", guide] + (["--options", a.options] if a.options else [])
        r = subprocess.run(cmd, capture_output=True, text=True)
        dt = time.time() - t0
        if r.returncode != 0:
            print(f"{s} {t}: bim failed: {r.stderr.strip()}", file=sys.stderr)
            rows.append({"pair": [s, t], "failed": r.stderr.strip()})
            continue
        info = json.loads(r.stdout)
        res = {"pair": [s, t], "bim_s": dt, "info_total_s": dict(info["timings_s"]).get("total")}
        for k in ("guide_switched", "guide_plain_agreement", "guide_filtered_agreement", "flipped_faces"):
            res[k] = info.get(k)
        for name, extra in [("landmarks", ["--gt-vts", vts, vts, "--gt-sym", svts]),
                            ("all", ["--gt", "identity", "--max-points", str(a.max_points)])]:
            mo = os.path.join(a.workdir, f"{s}_{t}_{name}.json")
            e = subprocess.run([sys.executable, a.evaluator, "--source", S, "--target", T,
                                "--pred", mp, "--jobs", "2", "--out", mo] + extra,
                               capture_output=True, text=True)
            if e.returncode != 0:
                print(f"{s} {t}: evaluator failed: {e.stderr.strip()}", file=sys.stderr)
                continue
            res[name] = json.load(open(mo))
        rows.append(res)
        lmk = res.get("landmarks", {})
        print(f"{s} {t}: {dt:.1f}s landmarks {summ(lmk)} all {summ(res.get('all', {}))}", flush=True)
    ref = read_reference(a.reference)
    ok = [r for r in rows if "landmarks" in r]
    summary = {"pairs_attempted": len(rows), "pairs_evaluated": len(ok),
               "reference_blended_percent": {str(k): ref_at(ref, k) for k in (0.05, 0.1, 0.25)}}
    for name in ("landmarks", "all"):
        for tt in (0.05, 0.1, 0.25):
            vals = [frac_at(r[name], tt) for r in ok if name in r]
            if vals:
                summary[f"{name}_percent_at_{tt}"] = 100 * sum(vals) / len(vals)
        if name == "landmarks":
            for tt in (0.05, 0.1, 0.25):
                vals = [frac_at(r[name], tt, sym=True) for r in ok]
                summary[f"landmarks_allowing_flips_percent_at_{tt}"] = 100 * sum(vals) / len(vals)
        st = [first_map(r[name])["continuity"]["frac_edge_stretch_gt5"] for r in ok if name in r]
        if st:
            summary[f"{name}_edge_stretch_gt5"] = sum(st) / len(st)
        means = [mean_of(r[name]) for r in ok if name in r]
        if means:
            summary[f"{name}_mean_error"] = sum(means) / len(means)
    ts = [r["bim_s"] for r in ok]
    if ts:
        summary["bim_seconds_mean"] = sum(ts) / len(ts)
    print(json.dumps(summary, indent=2))
    if a.out:
        json.dump({"summary": summary, "rows": rows}, open(a.out, "w"), indent=1)


def first_map(m):
    # eval_map.py output: {"meta": ..., "results": {"pred": metrics}}
    return next(iter(m["results"].values()))


def frac_at(m, t, sym=False):
    mm = first_map(m)
    if sym:
        mm = mm["sym"]
    return mm["curve"][int(round(t / 0.0025))]


def mean_of(m):
    return first_map(m)["mean"]


def ref_at(ref, t):
    k = min(ref, key=lambda x: abs(x - t))
    return ref[k]


def summ(m):
    if not m:
        return "-"
    try:
        return f"mean {mean_of(m):.4f} <=0.05 {frac_at(m, 0.05):.3f} <=0.1 {frac_at(m, 0.1):.3f}"
    except Exception as ex:  # noqa
        return f"? ({ex})"


if __name__ == "__main__":
    main()
