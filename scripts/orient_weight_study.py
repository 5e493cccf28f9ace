#!/usr/bin/env python3
"""Orientation term study (issue 13, "why is our descriptor map worse than pyFM's on TOSCA"):
`flowmatch fmap --zoomout` at several `--orient-weight` values on TOSCA-5k / FAUST-5k / SCAPE
pairs, each map evaluated by the independent evaluator (peers/eval_map.py).

USAGE
  python3 scripts/orient_weight_study.py --flowmatch target/release/flowmatch \
      --data ../shared/data --evaluator ../shared/peers/eval_map.py \
      --set tosca --pairs "cat0 cat1" "centaur0 centaur1" --weights 0 0.01 0.1 1 \
      [--geodesic exact|heat] [--max-points 500] --work /tmp/ow --out docs/results/orient_weight.md
  python3 scripts/orient_weight_study.py ... --configs 'all0.1=--orient-weight 0.1' \
      'hw1=--orient-weight 1 --family-weights 1,1,0,0,0' ...   # named fmap argument sets instead

Bases (k = 150) are computed once per mesh by `flowmatch basis`; the fit and ZoomOut use the
fmap defaults otherwise. The report (markdown) gets one row per (pair, weight) with the evaluator's
mean error, the symmetric-tolerant mean, stretch>5 and flipped faces of `map_zoomout` and
`map_nn`, then the mean per weight, and the command line that produced it.
"""
import argparse, json, os, shlex, subprocess, sys

ap = argparse.ArgumentParser()
ap.add_argument("--flowmatch", required=True)
ap.add_argument("--data", required=True)
ap.add_argument("--evaluator", required=True)
ap.add_argument("--set", choices=["tosca", "faust", "scape"], required=True)
ap.add_argument("--pairs", nargs="+", required=True, help='"SRC TGT" strings')
ap.add_argument("--weights", nargs="+", type=float, default=[])
ap.add_argument("--configs", nargs="+", default=[],
                help="'LABEL=fmap arguments' per configuration (instead of --weights)")
ap.add_argument("--geodesic", choices=["exact", "heat"], default="exact")
ap.add_argument("--max-points", type=int, default=500)
ap.add_argument("--extra", default="", help="extra fmap arguments, e.g. '--zo-fit-k 30'")
ap.add_argument("--work", required=True)
ap.add_argument("--out", required=True)
args = ap.parse_args()
os.makedirs(args.work, exist_ok=True)
CONFIGS = [(f"{w:g}", ["--orient-weight", str(w)]) for w in args.weights] + \
    [(c.split("=", 1)[0], shlex.split(c.split("=", 1)[1])) for c in args.configs]
if not CONFIGS:
    sys.exit("give --weights or --configs")


def mesh_path(name):
    if args.set == "scape":
        return os.path.join(args.data, "scape", "Meshes", name + ".off")
    sub = "tosca-5k" if args.set == "tosca" else "faust-5k"
    return os.path.join(args.data, sub, "vtx_5k", name + ".off")


def gt_args(src, tgt):
    if args.set == "scape":
        return ["--gt", "identity"]
    sub = "tosca-5k" if args.set == "tosca" else "faust-5k"
    c = os.path.join(args.data, sub, "vtx_5k", "corres")
    return ["--gt-vts", f"{c}/{src}.vts", f"{c}/{tgt}.vts", "--gt-sym", f"{c}/{tgt}.sym.vts"]


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{r.stderr[-2000:]}")
    return r.stdout


def basis(name):
    d = os.path.join(args.work, "basis", name)
    if not os.path.exists(os.path.join(d, "evecs.npy")):
        os.makedirs(d, exist_ok=True)
        run([args.flowmatch, "basis", mesh_path(name), "--k", "150", "--out-dir", d])
    return d


def read_map(p):
    return [int(l) for l in open(p) if l.strip() and not l.startswith("#")]


rows = []
for pair in args.pairs:
    src, tgt = pair.split()
    bs, bt = basis(src), basis(tgt)
    for w, cargs in CONFIGS:
        d = os.path.join(args.work, f"{src}_{tgt}_w{w}")
        os.makedirs(d, exist_ok=True)
        run([args.flowmatch, "fmap", mesh_path(src), mesh_path(tgt), "--k", "150", "--zoomout",
             "--source-basis", bs, "--target-basis", bt, "--out-dir", d] + cargs
            + shlex.split(args.extra))
        pred = os.path.join(d, "pred.json")
        json.dump({"map_nn": read_map(os.path.join(d, "map_nn.txt")),
                   "map_zoomout": read_map(os.path.join(d, "map_zoomout.txt"))}, open(pred, "w"))
        met = os.path.join(d, "metrics.json")
        run([sys.executable, args.evaluator, "--source", mesh_path(src), "--target", mesh_path(tgt),
             "--pred", pred, "--geodesic", args.geodesic, "--max-points", str(args.max_points),
             "--jobs", "1", "--out", met] + gt_args(src, tgt))
        m = json.load(open(met))
        row = {"pair": f"{src}→{tgt}", "w": w}
        for key in ("map_zoomout", "map_nn"):
            e = m["results"][key]
            row[key] = (e["mean"], e.get("sym", {}).get("mean", float("nan")),
                        e["continuity"]["frac_edge_stretch_gt5"], e["continuity"]["frac_faces_flipped"])
        rows.append(row)
        print(row, file=sys.stderr, flush=True)

cmd = " ".join(shlex.quote(a) for a in sys.argv)
parent = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))) + "/"
with open(args.out, "w") as f:
    title = "Orientation term of the ZoomOut initial fit" if not args.configs else \
        "Descriptor fits of the ZoomOut candidates"
    f.write(f"# {title}: {args.set}\n\n")
    if args.configs:
        f.write("Configurations (`flowmatch fmap --zoomout` arguments): " +
                "; ".join(f"`{c}`" for c in args.configs) + ".\n\n")
    f.write(f"Written by `python3 {cmd.replace(parent, '../')}`.\n\n")
    f.write(f"Evaluator: `peers/eval_map.py --geodesic {args.geodesic} --max-points {args.max_points}`; "
            "errors normalised by sqrt(target area).\n\n")
    f.write("| pair | orient weight | ZoomOut mean | ZoomOut sym-tol mean | ZoomOut stretch>5 | ZoomOut flipped | NN mean |\n|---|---|---|---|---|---|---|\n")
    for r in rows:
        z, n = r["map_zoomout"], r["map_nn"]
        f.write(f"| {r['pair']} | {r['w']} | {z[0]:.4f} | {z[1]:.4f} | {z[2]:.4f} | {z[3]:.4f} | {n[0]:.4f} |\n")
    f.write("\n| orient weight | pairs | mean ZoomOut error | mean stretch>5 |\n|---|---|---|---|\n")
    for w, _ in CONFIGS:
        sel = [r for r in rows if r["w"] == w]
        f.write(f"| {w} | {len(sel)} | {sum(r['map_zoomout'][0] for r in sel) / len(sel):.4f} | "
                f"{sum(r['map_zoomout'][2] for r in sel) / len(sel):.4f} |\n")
    if len(CONFIGS) > 1:
        best = {}
        for r in rows:
            if r["pair"] not in best or r["map_zoomout"][0] < best[r["pair"]][0]:
                best[r["pair"]] = (r["map_zoomout"][0], r["w"])
        f.write("\nBest configuration per pair (by ground truth, for reading only): " +
                ", ".join(f"{p} {w} ({e:.4f})" for p, (e, w) in best.items()) +
                f"; mean of the per-pair best {sum(e for e, _ in best.values()) / len(best):.4f}.\n")
print(args.out)
