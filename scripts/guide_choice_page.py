#!/usr/bin/env python3
"""Choice of T0 and of the flow's C (issue 13): docs/results/guide_choice.md.

Reads the match JSONs of a `quality_report.py` run (WORKDIR/SET/PAIR/match.json, made with the
default `choose_by = t0_agreement`) and the set's JSON of an earlier report (`--before`, e.g.
`git show cf241b8:docs/results/quality/scape71.json`), and writes, per set: the pairs whose
final error is above `--wrong` in either run (before / after, flowmatch's own heat-method metric
of the final map, as `quality_report.py` records it); for those pairs BIM's T0 candidates
(ZoomOut energy / descriptor discrepancy / ground-truth chord error) and the functional-map
candidates (ZoomOut energy / T0 agreement / BIM guide agreement); and over every pair with
several T0 candidates, how often the least descriptor discrepancy (the rule) and the least
ZoomOut energy (the rule before) pick the candidate of least ground-truth chord error.

USAGE
  git show 8b8ed39:docs/results/quality/scape71.json > /tmp/scape71_before.json
  python3 scripts/guide_choice_page.py --workdir /tmp/quality --set scape71 \
      --before /tmp/scape71_before.json --before-label 'main cf241b8' \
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
choices = [x[4]["functional_map"]["initial_map_choice"] for x in rows
           if x[4]["functional_map"].get("initial_map_choice") is not None]


def argmin(cands, key):
    return min(range(len(cands)), key=lambda i: cands[i][key])


def oracle_hits(key):
    """Pairs where the least `key` is the candidate of least ground-truth chord error (ties
    within 0.005 count as hits: two near-identical maps)."""
    hits = 0
    for ch in choices:
        c = ch["candidates"]
        if any(x.get("gt_chord_error") is None for x in c):
            continue
        best = min(x["gt_chord_error"] for x in c)
        hits += c[argmin(c, key)]["gt_chord_error"] <= best + 0.005
    return hits


with_gt = sum(all(x.get("gt_chord_error") is not None for x in ch["candidates"]) for ch in choices)
not_first = sum(ch["kept"] != 0 for ch in choices)
# the rule as the pipeline applies it (`t0_choice::kept_candidate`): the kept candidate
kept_hits = 0
for ch in choices:
    c = ch["candidates"]
    if all(x.get("gt_chord_error") is not None for x in c):
        kept_hits += c[ch["kept"]]["gt_chord_error"] <= min(x["gt_chord_error"] for x in c) + 0.005
# DESCRIPTOR_SLACK: a candidate's discrepancy / the pair's least, for wrong candidates (chord error
# above 0.1 and twice the pair's best) and right ones (within 0.005 of the best)
wrong_ratios, right_ratios = [], []
for ch in choices:
    c = ch["candidates"]
    if not all(x.get("gt_chord_error") is not None for x in c):
        continue
    best = min(x["gt_chord_error"] for x in c)
    least = min(x["descriptor_discrepancy"] for x in c)
    for x in c:
        ratio = x["descriptor_discrepancy"] / least if least > 0 else float("inf")
        if x["gt_chord_error"] > max(0.1, 2 * best):
            wrong_ratios.append(ratio)
        elif x["gt_chord_error"] <= best + 0.005:
            right_ratios.append(ratio)
reverse_kept = sum(ch["candidates"][ch["kept"]]["selection"]["kind"] == "reverse" for ch in choices)

lines = [
    "# Choice of T0 and of the flow's C (issue 13)", "",
    "Written by `scripts/guide_choice_page.py`; do not edit by hand. Errors are flowmatch's own metric "
    "of the final map (heat-method geodesic error / sqrt(target area) on 500 points, as "
    "`scripts/quality_report.py` records it), so both columns are measured alike.", "",
    "- Command: `python3 scripts/guide_choice_page.py " + " ".join(shlex.quote(rel(x)) for x in sys.argv[1:]) + "`",
    f"- Before: {a.before_label}.",
    "- After: the match JSONs of the quality run in the workdir (default `choose_by = t0_agreement`); "
    f"binary and commit in docs/results/quality/{a.set}.json.", "",
    f"| {a.set} | pairs | mean final | pairs above {a.wrong} |", "|---|---|---|---|",
    f"| before | {len(rows)} | {mean_b:.4f} | {len(wrong_b)} |",
    f"| after | {len(rows)} | {mean_a:.4f} | {len(wrong_a)} |", "",
    f"BIM's selections gave more than one map on {len(choices)} pairs; T0 is not BIM's own result on "
    f"{not_first} of them (the inverted reverse BIM map on {reverse_kept}). Of the {with_gt} with a "
    f"ground truth, the kept candidate (the pipeline's rule, `t0_choice::kept_candidate`) is the one "
    f"of least ground-truth chord error (within 0.005) on {kept_hits}; the least descriptor "
    f"discrepancy alone would be on {oracle_hits('descriptor_discrepancy')}, the least ZoomOut "
    f"energy alone on {oracle_hits('zoomout_energy')}.", "",
    "Descriptor discrepancy / the pair's least (`t0_choice::DESCRIPTOR_SLACK` = 0.2 keeps ratios up to "
    f"1.2): wrong candidates (chord error above 0.1 and twice the pair's best), {len(wrong_ratios)}: "
    f"least ratio {min(wrong_ratios, default=float('nan')):.2f}; right ones (within 0.005 of the best), "
    f"{len(right_ratios)}: largest ratio {max(right_ratios, default=float('nan')):.2f}.", "",
    f"## Pairs above {a.wrong} before or after", "",
    "| pair | before final | after T0 | after final | chosen C | T0 candidates: ZoomOut energy / descriptor discrepancy / GT chord error (kept in bold) | C candidates: energy / T0 agreement / BIM guide agreement |",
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

    def t0c(i, c):
        sel = c["selection"]["kind"] + ("" if c["selection"].get("index") is None else f" {c['selection']['index']}")
        txt = f"{sel}: {c['zoomout_energy']:.2f} / {c['descriptor_discrepancy']:.3f} / {f4(c.get('gt_chord_error'))}"
        return f"**{txt}**" if i == choice["kept"] else txt
    kept = "–" if choice is None else "; ".join(t0c(i, c) for i, c in enumerate(choice["candidates"]))
    lines.append(f"| {p} | {f4(b)} | {f4(t0)} | {f4(fin)} | {fm['chosen']} | {kept} | {cands} |")
lines += ["", "## Every pair", "", "| pair | before final | after final |", "|---|---|---|"]
lines += [f"| {p} | {f4(b)} | {f4(fin)} |" for p, b, fin, _, _ in rows]
os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
open(a.out, "w").write("\n".join(lines) + "\n")
print(a.out)
