#!/usr/bin/env python3
"""The paper's §7 experiments (issue 5) with the `flowmatch` binary; writes small reports
(markdown tables, aggregate JSON, SVG curves) under docs/results/.

usage: paper_experiments.py EXPERIMENT [--flowmatch BIN] [--data DIR] [--work DIR] [--out DIR]
EXPERIMENT:
  blend     §7.1: C = (1-a) C_gt + a C_{S o gt}, a in {0, 0.25, 0.5} (`eval --fmap-blend a`) on
            FAUST-5k pairs (dense .vts ground truth with .sym.vts); T0 = BIM.
  computed  §7.2 and Fig. 5: `eval --methods nn,zoomout,flow` on SCAPE pairs (C from
            descriptors, T0 = BIM): error, distortion and area-ratio curves.
  timings   Table 1: `flowmatch match` stage timings, one pair per mesh size of the data.
  basis     §7.3: flow error against the number of fields n and the basis size k, one pair,
            T0 = BIM computed once (`flowmatch bim`), C from descriptors.
Every command run is printed and recorded with `uptime` in the report.
"""
import argparse, json, os, shutil, subprocess, sys, time

ap = argparse.ArgumentParser()
ap.add_argument("experiment", choices=["blend", "computed", "timings", "basis"])
ap.add_argument("--flowmatch", default="target/release/flowmatch")
ap.add_argument("--data", default="../shared/data")
ap.add_argument("--work", default="/tmp/flowmatch-paper")
ap.add_argument("--out", default="docs/results")
ap.add_argument("--pairs", type=int, default=None, help="number of pairs (default per experiment)")
args = ap.parse_args()
os.makedirs(args.work, exist_ok=True)
os.makedirs(args.out, exist_ok=True)
log = []


def uptime():
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


PARENT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))) + "/"


def shown(cmd):
    """The command as written in the reports: the repository's parent folder as `../`."""
    return " ".join(cmd).replace(PARENT, "../")


def run(cmd):
    up = uptime()
    print("+", " ".join(cmd), file=sys.stderr, flush=True)
    t = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.time() - t
    if r.returncode != 0:
        sys.exit(f"failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr[-3000:]}")
    log.append((shown(cmd), up, dt))
    return r.stdout


def write_report(name, title, lines):
    path = os.path.join(args.out, f"{name}.md")
    with open(path, "w") as f:
        f.write(f"# {title}\n\n")
        f.write("\n".join(lines) + "\n\n")
        f.write("Commands (wall seconds, `uptime` before each):\n\n```\n")
        for c, up, dt in log:
            f.write(f"{c}\n    # {dt:.1f} s; {up}\n")
        f.write("```\n")
    print(f"wrote {path}", file=sys.stderr)


def pair_file(src_list, n, name):
    with open(src_list) as f:
        pairs = [l.split() for l in f if l.strip()][:n]
    p = os.path.join(args.work, name)
    with open(p, "w") as f:
        f.writelines(f"{a} {b}\n" for a, b in pairs)
    return p, pairs


def fmt(x, d=4):
    return "–" if x is None else f"{x:.{d}f}"


def copy_svgs(src_dir, dst_dir, names):
    os.makedirs(dst_dir, exist_ok=True)
    for n in names:
        s = os.path.join(src_dir, n)
        if os.path.isfile(s):
            shutil.copy(s, os.path.join(dst_dir, n))
    # The aggregate with 4 significant digits (the data behind the SVGs, kept small).
    def rnd(x):
        if isinstance(x, float):
            return float(f"{x:.4g}")
        if isinstance(x, list):
            return [rnd(v) for v in x]
        if isinstance(x, dict):
            return {k: rnd(v) for k, v in x.items()}
        return x
    agg = json.load(open(os.path.join(src_dir, "aggregate.json")))
    with open(os.path.join(dst_dir, "aggregate.json"), "w") as f:
        json.dump(rnd(agg), f, separators=(",", ":"))


if args.experiment == "blend":
    data = os.path.join(args.data, "faust-5k")
    all_pairs = os.path.join(args.work, "faust_pairs_all.txt")
    with open(os.path.join(data, "test_pairs.txt")) as f:
        ok = [l.split() for l in f if l.strip() and all(
            os.path.isfile(os.path.join(data, "vtx_5k", x + ".off")) for x in l.split())]
    with open(all_pairs, "w") as f:
        f.writelines(f"{a} {b}\n" for a, b in ok)
    pf, pairs = pair_file(all_pairs, args.pairs or 2, "blend_pairs.txt")
    rows = []
    for a in ["0", "0.25", "0.5"]:
        out = os.path.join(args.work, f"blend_{a}")
        if not os.path.isfile(os.path.join(out, "aggregate.json")):
            run([args.flowmatch, "eval", data, "--pairs", pf, "--methods", "nn,flow",
                 "--fmap-blend", a, "--out-dir", out])
        agg = json.load(open(os.path.join(out, "aggregate.json")))["methods"]
        copy_svgs(out, os.path.join(args.out, "sym_blend", f"alpha_{a}"),
                  ["errors.svg", "errors_allowing_flips.svg"])
        per = {}
        for p in pairs:
            r = json.load(open(os.path.join(out, "pairs", f"{p[0]}_{p[1]}.json")))
            per[f"{p[0]}→{p[1]}"] = {m: (v["geodesic_error"]["mean"],
                                         v["geodesic_error"].get("symmetric_only_mean"))
                                     for m, v in r["methods"].items()}
        rows.append((a, agg, per))
    lines = [
        f"FAUST-5k, pairs {', '.join(a + '→' + b for a, b in pairs)} (first lines of "
        "`test_pairs.txt` within 080–089). SCAPE has no dense symmetric map (only the 36 "
        "landmarks of `Corrs/1.sym.info`), so FAUST-5k's `.sym.vts` is used. "
        "`C = (1-α) C_gt + α C_{S∘gt}` with C_gt, C_{S∘gt} = `pointmap_to_fmap` of the dense "
        "ground truth and of its mirror (k = 150); T0 = Blended Intrinsic Maps; `nn` = the "
        "nearest-neighbour conversion of C; `flow` = the pipeline from T0 with that C. "
        "Errors: mean geodesic error / sqrt(area) over 2000 seeded ground-truth pairs (heat method "
        "with the chord bound); \"vs S∘gt\" = against the mirrored ground truth alone (small "
        "when the map is flipped).", "",
        "| α | T0 (BIM) direct / vs S∘gt | NN of C direct / vs S∘gt | flow direct / vs S∘gt |",
        "|---|---|---|---|"]
    for a, agg, per in rows:
        cell = lambda m: f"{fmt(agg[m]['mean_error'])} / {fmt(agg[m]['mean_error_symmetric_gt'])}"
        lines.append(f"| {a} | {cell('initial')} | {cell('nn')} | {cell('flow')} |")
    lines += ["", "Per pair (direct / vs S∘gt):", "",
              "| α | pair | T0 | NN | flow |", "|---|---|---|---|---|"]
    for a, agg, per in rows:
        for p, v in per.items():
            c = lambda m: f"{fmt(v[m][0])} / {fmt(v[m][1])}"
            lines.append(f"| {a} | {p} | {c('initial')} | {c('nn')} | {c('flow')} |")
    lines += ["", "Curves: `sym_blend/alpha_*/errors.svg` (direct) and "
              "`errors_allowing_flips.svg`."]
    write_report("sym_blend", "§7.1 symmetry blending", lines)

elif args.experiment == "computed":
    data = os.path.join(args.data, "scape")
    pf, pairs = pair_file(os.path.join(data, "pairs_BIM71.txt"), args.pairs or 3,
                          "computed_pairs.txt")
    out = os.path.join(args.work, "computed")
    run([args.flowmatch, "eval", data, "--pairs", pf, "--methods", "nn,zoomout,flow",
         "--out-dir", out])
    copy_svgs(out, os.path.join(args.out, "scape_computed"),
              ["errors.svg", "distortion.svg", "area_ratio.svg"])
    agg = json.load(open(os.path.join(out, "aggregate.json")))["methods"]
    names = {"initial": "T0 = BIM", "nn": "NN of C", "zoomout": "ZoomOut of C", "flow": "flow"}
    lines = [
        f"SCAPE, the first {len(pairs)} pairs of `pairs_BIM71.txt` "
        f"({', '.join(a + '→' + b for a, b in pairs)}); k = 150, C from descriptors "
        "(one C per pair shared by NN, ZoomOut and flow), T0 = BIM, 50 Hodge fields. "
        "Errors over 2000 seeded points per pair (heat geodesics with the chord bound), "
        "normalised by sqrt(area).", "",
        "| method | mean error | median | stretch>5 | stretch p99 | area>10 | area<0.1 | flipped | s/pair |",
        "|---|---|---|---|---|---|---|---|---|"]
    for m in ["initial", "nn", "zoomout", "flow"]:
        a = agg.get(m)
        if a is None:
            continue
        lines.append(
            f"| {names[m]} | {fmt(a['mean_error'])} | {fmt(a['median_error'])} | "
            f"{a['edge_stretch_frac_above_5']:.4f} | {a['edge_stretch_p99']:.2f} | "
            f"{a['area_frac_above_10']:.4f} | {a['area_frac_below_0_1']:.4f} | "
            f"{a['frac_flipped']:.4f} | {fmt(a['mean_seconds'] or None, 1)} |")
    lines += ["", "Per pair mean error:", "", "| pair | " + " | ".join(
        names[m] for m in ["initial", "nn", "zoomout", "flow"] if m in agg) + " |",
        "|---" * (1 + sum(m in agg for m in names)) + "|"]
    for i, p in enumerate(pairs):
        vals = [fmt(dict(agg[m]["per_pair_mean_error"]).get(f"{p[0]}_{p[1]}"))
                for m in ["initial", "nn", "zoomout", "flow"] if m in agg]
        lines.append(f"| {p[0]}→{p[1]} | " + " | ".join(vals) + " |")
    lines += ["", "Curves (mean over pairs): `scape_computed/errors.svg` (cumulative error, "
              "Figs. 3–4), `scape_computed/distortion.svg` (Eq. 10, Fig. 5 left) and "
              "`scape_computed/area_ratio.svg` (cumulative log10 area ratios, Fig. 5 right). "
              "Seconds per pair include the shared bases and C; T0 = BIM's own time."]
    write_report("scape_computed", "§7.2 with a computed C, and Fig. 5", lines)

elif args.experiment == "timings":
    cases = [("SCAPE", os.path.join(args.data, "scape/Meshes/mesh000.off"),
              os.path.join(args.data, "scape/Meshes/mesh037.off"), "identity"),
             ("FAUST-5k", os.path.join(args.data, "faust-5k/vtx_5k/tr_reg_080.off"),
              os.path.join(args.data, "faust-5k/vtx_5k/tr_reg_084.off"),
              ":".join(os.path.join(args.data, "faust-5k/vtx_5k/corres", f)
                       for f in ["tr_reg_080.vts", "tr_reg_084.vts", "tr_reg_084.sym.vts"])),
             ("TOSCA-5k", os.path.join(args.data, "tosca-5k/vtx_5k/cat0.off"),
              os.path.join(args.data, "tosca-5k/vtx_5k/cat1.off"),
              ":".join(os.path.join(args.data, "tosca-5k/vtx_5k/corres", f)
                       for f in ["cat0.vts", "cat1.vts", "cat1.sym.vts"]))]
    stages = ["basis", "functional_map", "initial_map", "vector_field_basis", "optimisation",
              "flow", "baseline_nn", "metrics", "total"]
    lines = ["`flowmatch match SOURCE TARGET --ground-truth GT` with default options (k = 150, "
             "50 Hodge fields, C from descriptors, T0 = BIM, metrics of flow/T0/NN with 500 "
             "error points and 32 distortion sources). Seconds per stage from `timings_s`; "
             "the load is next to each command below.", "",
             "| set | vertices (N / M) | " + " | ".join(stages) + " | flow mean err | metrics / total |",
             "|---|---|" + "---|" * (len(stages) + 2)]
    for name, s, t, gt in cases:
        out = os.path.join(args.work, f"timing_{name}.json")
        run([args.flowmatch, "match", s, t, "--ground-truth", gt, "--out", out])
        r = json.load(open(out))
        ts = r["timings_s"]
        err = r["metrics"]["flow"].get("geodesic_error", {}).get("mean")
        lines.append(f"| {name} {os.path.basename(s)}→{os.path.basename(t)} | "
                     f"{r['source']['vertices']} / {r['target']['vertices']} | "
                     + " | ".join(fmt(ts.get(k), 2) for k in stages)
                     + f" | {fmt(err)} | {ts['metrics'] / ts['total']:.3f} |")
    write_report("timings", "Table 1: timings per mesh size", lines)

elif args.experiment == "basis":
    data = os.path.join(args.data, "scape/Meshes")
    s, t = os.path.join(data, "mesh000.off"), os.path.join(data, "mesh037.off")
    init = os.path.join(args.work, "bim_mesh000_mesh037.json")
    run([args.flowmatch, "bim", s, t, "--out", init])
    m = json.load(open(init))
    m.pop("vertex", None)  # keep the surface points (untagged InitialMap tries "vertex" first)
    json.dump(m, open(init, "w"))
    grid = [(150, n) for n in [10, 20, 30, 40, 50]] + [(50, 50), (100, 50)]
    lines = ["SCAPE mesh000→mesh037, T0 = BIM (computed once, `flowmatch bim`), C from "
             "descriptors at each k, Hodge fields; `flowmatch match --init T0 --k K --fields N "
             "--ground-truth identity`. Errors over the 500 seeded points of `match`.", "",
             "| k | n fields | flow mean err | T0 mean err | NN mean err | flow stretch>5 | "
             "objective initial → final | iterations | optimisation s | total s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for k, n in grid:
        out = os.path.join(args.work, f"basis_k{k}_n{n}.json")
        run([args.flowmatch, "match", s, t, "--init", init, "--k", str(k), "--fields", str(n),
             "--ground-truth", "identity", "--out", out])
        r = json.load(open(out))
        e = lambda w: r["metrics"][w]["geodesic_error"]["mean"]
        o = r["objective"]
        lines.append(f"| {k} | {n} | {fmt(e('flow'))} | {fmt(e('initial'))} | {fmt(e('nn'))} | "
                     f"{r['metrics']['flow']['edge_stretch']['frac_above_5']:.4f} | "
                     f"{o['initial']:.4g} → {o['final']:.4g} | {o['iterations']} | "
                     f"{r['timings_s']['optimisation']:.1f} | {r['timings_s']['total']:.1f} |")
    write_report("basis_study", "§7.3 basis sizes: n fields and k eigenfunctions", lines)
