#!/usr/bin/env python3
"""Candidate choice by agreement with T0 (issue 13): docs/results/guide_choice.md.

Reads the match JSONs of a `quality_report.py` run (WORKDIR/SET/PAIR/match.json, made with the
default `choose_by = t0_agreement`) and the set's JSON of an earlier report made with the
energy-only rule (`--before`, e.g. `git show 8b8ed39:docs/results/quality/scape71.json`), and
writes, per set: the pairs whose final error is above `--wrong` in either run (before / after,
flowmatch's own heat-method metric of the final map, as `quality_report.py` records it), then
for the listed pairs the candidates' ZoomOut energies, agreements with T0 and BIM guide
agreements, which map became T0 and which C the flow followed.

USAGE
  git show 8b8ed39:docs/results/quality/scape71.json > /tmp/scape71_before.json
  python3 scripts/guide_choice_page.py --workdir /tmp/quality --set scape71 \
      --before /tmp/scape71_before.json --before-label 'main 8b8ed39 (energy)' \
      --out docs/results/guide_choice.md
"""
import argparse, json, os, shlex, statistics, sys

ap = argparse.ArgumentParser()
ap.add_argument("--workdir", required=True, help="quality_report.py --workdir of the new run")
ap.add_argument("--set", default="scape71")
ap.add_argument("--before", required=True, help="SET.json of the earlier quality_report.py run")
ap.add_argument("--before-label", default="before")
ap.add_argument("--wrong", type=float, default=0.1, help="a final error above this is a wrong map")
ap.add_argument("--out", required=True)
a = ap.parse_args()


def final_of(rec):
    own = (rec.get("flowmatch") or {}).get("own") or {}
    f = own.get("refine") or own.get("flow") or {}
    return f.get("mean")


before = {r["pair"]: r for r in json.load(open(a.before))["records"]}
set_dir = os.path.join(a.workdir, a.set)
after = {}
for name in sorted(os.listdir(set_dir)):
    path = os.path.join(set_dir, name, "match.json")
    if os.path.exists(path):
        after[name.replace("__", "->")] = json.load(open(path))


def own_mean(res, stage):
    m = (res.get("metrics") or {}).get(stage) or {}
    if stage == "flow":
        m = m.get("map") or {}
    g = m.get("geodesic_error") or {}
    return g.get("mean")


pairs = [p for p in before if p in after]
if not pairs:
    sys.exit(f"no pair of {a.before} has a match JSON under {set_dir}")
f4 = lambda x: "–" if x is None else f"{x:.4f}"
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def rel(x):
    """A path argument relative to the repository (the page names no machine folder)."""
    return os.path.relpath(x, REPO) if os.path.isabs(x) and os.path.exists(x) else x
rows = []
for p in pairs:
    b, r = final_of(before[p]), after[p]
    rows.append((p, b, own_mean(r, "refine") or own_mean(r, "flow"), own_mean(r, "initial"), r))
mean_b = statistics.mean(x[1] for x in rows if x[1] is not None)
mean_a = statistics.mean(x[2] for x in rows if x[2] is not None)
wrong_b = [x for x in rows if x[1] is not None and x[1] > a.wrong]
wrong_a = [x for x in rows if x[2] is not None and x[2] > a.wrong]
switched = [x for x in rows if (x[4]["functional_map"].get("initial_map_choice") is not None)]
kept_plain = [x for x in switched if x[4]["functional_map"]["initial_map_choice"]["kept"] == "plain"]

lines = [
    "# Candidate choice by agreement with T0 (issue 13)", "",
    "Written by `scripts/guide_choice_page.py`; do not edit by hand. Errors are flowmatch's own metric "
    "of the final map (heat-method geodesic error / sqrt(target area) on 500 points, as "
    "`scripts/quality_report.py` records it), so both columns are measured alike.", "",
    "- Command: `python3 scripts/guide_choice_page.py " + " ".join(shlex.quote(rel(x)) for x in sys.argv[1:]) + "`",
    f"- Before: {a.before_label} (`choose_by = energy` behaviour: the least-energy descriptor candidate "
    "guides BIM, the least-energy candidate is the flow's C, every candidate starts the refinement).",
    "- After: the match JSONs of the quality run in the workdir (default `choose_by = t0_agreement`); "
    f"binary and commit in docs/results/quality/{a.set}.json.", "",
    f"| {a.set} | pairs | mean final | pairs above {a.wrong} |", "|---|---|---|---|",
    f"| before | {len(rows)} | {mean_b:.4f} | {len(wrong_b)} |",
    f"| after | {len(rows)} | {mean_a:.4f} | {len(wrong_a)} |", "",
    f"A guide switched BIM's selection on {len(switched)} pairs; plain BIM's map was kept as T0 on "
    f"{len(kept_plain)} of them (its ZoomOut energy was the smaller).", "",
    f"## Pairs above {a.wrong} before or after", "",
    "| pair | before final | after T0 | after final | chosen C | T0 kept | candidates: energy / T0 agreement / BIM guide agreement |",
    "|---|---|---|---|---|---|---|",
]
for p, b, fin, t0, r in rows:
    if not ((b or 0) > a.wrong or (fin or 0) > a.wrong):
        continue
    fm = r["functional_map"]
    cands = "; ".join(
        f"{c['origin']}{'' if c.get('orient_weight') is None else ' ' + str(c['orient_weight'])}: "
        f"{c['zoomout_energy']:.2f} / {f4(c.get('t0_agreement'))} / {f4(c.get('bim_guide_agreement'))}"
        for c in fm.get("candidates", []))
    choice = fm.get("initial_map_choice")
    kept = "–" if choice is None else (
        f"{choice['kept']} ({choice['guided_zoomout_energy']:.2f} guided, {choice['plain_zoomout_energy']:.2f} plain)")
    lines.append(f"| {p} | {f4(b)} | {f4(t0)} | {f4(fin)} | {fm['chosen']} | {kept} | {cands} |")
lines += ["", "## Every pair", "", "| pair | before final | after final |", "|---|---|---|"]
lines += [f"| {p} | {f4(b)} | {f4(fin)} |" for p, b, fin, _, _ in rows]
os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
open(a.out, "w").write("\n".join(lines) + "\n")
print(a.out)
