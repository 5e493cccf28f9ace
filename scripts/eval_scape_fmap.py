#!/usr/bin/env python3
"""SCAPE evaluation of `flowmatch fmap` (NN and ZoomOut maps) with the independent evaluator.

    python3 scripts/eval_scape_fmap.py --bin target/release/flowmatch --bases DIR --work DIR \
        [--pairs 10] [--pyfm] [--jobs 2] [-- extra flowmatch fmap args]

For the first --pairs lines of data/scape/pairs_BIM71.txt: runs
`flowmatch fmap SRC TGT --k 150 --zoomout --source-basis BASES/SRC --target-basis BASES/TGT`
(basis dirs as written by `flowmatch basis` or scripts/scipy_basis.py; computed when --bases is
absent), then ../shared/peers/eval_map.py --gt identity on {map_nn, map_zoomout}. With
--pyfm, also runs ../shared/peers/pyfm_baseline.py --zoomout on the pair and evaluates its
maps in the same run. Writes WORK/summary.json and prints one line per pair.
"""
import argparse, json, os, subprocess, sys, time

SHARED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared")


def run(cmd):
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{r.stderr}")
    return r.stdout, time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="target/release/flowmatch")
    ap.add_argument("--bases"); ap.add_argument("--work", required=True)
    ap.add_argument("--pairs", type=int, default=10); ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--pyfm", action="store_true"); ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("extra", nargs="*")
    a = ap.parse_args()
    os.makedirs(a.work, exist_ok=True)
    pairs = [l.split() for l in open(f"{SHARED}/data/scape/pairs_BIM71.txt") if l.strip()]
    pairs = pairs[a.first:a.first + a.pairs]
    summary = []
    for s, t in pairs:
        src = f"{SHARED}/data/scape/Meshes/{s}.off"; tgt = f"{SHARED}/data/scape/Meshes/{t}.off"
        d = os.path.join(a.work, f"{s}-{t}")
        cmd = [a.bin, "fmap", src, tgt, "--k", "150", "--zoomout", "--out-dir", d] + a.extra
        if a.bases:
            cmd += ["--source-basis", f"{a.bases}/{s}", "--target-basis", f"{a.bases}/{t}"]
        out, _ = run(cmd)
        info = json.loads(out)
        pred = {k: [int(x) for x in open(os.path.join(d, f"{k}.txt"))] for k in ("map_nn", "map_zoomout")}
        row = {"pair": f"{s}->{t}", "ours_timings_s": info["timings_s"]}
        if a.pyfm:
            pj = os.path.join(d, "pyfm.json")
            run([sys.executable, f"{SHARED}/peers/pyfm_baseline.py", src, tgt, "--k", "150", "--zoomout", "--out", pj])
            p = json.load(open(pj))
            pred["map_pyfm_nn"] = p["map_nn"]; pred["map_pyfm_zoomout"] = p["map_zoomout"]
            row["pyfm_timings_s"] = p["timings_s"]
        pf = os.path.join(d, "pred.json"); json.dump(pred, open(pf, "w"))
        mf = os.path.join(d, "metrics.json")
        run([sys.executable, f"{SHARED}/peers/eval_map.py", "--source", src, "--target", tgt,
             "--pred", pf, "--gt", "identity", "--jobs", str(a.jobs), "--out", mf])
        m = json.load(open(mf))["results"]
        row["metrics"] = {k: {kk: v[kk] for kk in ("mean", "median", "frac_lt_0.05", "frac_lt_0.10") if kk in v} for k, v in m.items()}
        summary.append(row)
        json.dump(summary, open(os.path.join(a.work, "summary.json"), "w"), indent=1)
        print(row["pair"], " ".join(f"{k}={v['mean']:.4f}" for k, v in row["metrics"].items()), flush=True)
    names = summary[0]["metrics"].keys() if summary else []
    means = {k: sum(r["metrics"][k]["mean"] for r in summary) / len(summary) for k in names}
    print("MEAN over", len(summary), "pairs:", " ".join(f"{k}={v:.4f}" for k, v in means.items()))
    json.dump({"pairs": summary, "mean": means}, open(os.path.join(a.work, "summary.json"), "w"), indent=1)


if __name__ == "__main__":
    main()
