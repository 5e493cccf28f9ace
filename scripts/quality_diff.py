#!/usr/bin/env python3
"""Before/after table of two runs of `scripts/quality_report.py` on the same set: per pair and in
the mean, eval_map's mean error, stretch>5 and flipped faces of the final map, from the two
SET.json files (no tool is run).

USAGE
  python3 scripts/quality_diff.py --before OLD/SET.json --after NEW/SET.json \
      [--before-label TEXT] [--after-label TEXT] [--out FILE.md] [--changed-only]

A file may be given as REV:PATH (e.g. `fcf44e4:docs/results/quality/scape71.json`): the file as
committed in REV of this repository (`git show`). Pairs are matched by name; only pairs fully evaluated in both runs count in the means. The page
names both runs' binaries and commits (from the files) and this command line.
"""
import argparse, json, os, shlex, subprocess, sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

KEYS = [("mean", "mean error"), ("stretch5", "stretch>5"), ("flipped", "flipped faces")]


def load(path):
    if not os.path.exists(path) and ":" in path:
        r = subprocess.run(["git", "-C", REPO, "show", path], capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"error: {path}: {r.stderr.strip()}")
        d = json.loads(r.stdout)
    else:
        with open(path) as f:
            d = json.load(f)
    recs = {}
    for r in d.get("records", []):
        fin = (r.get("eval") or {}).get("final")
        if r.get("status") == "ok" and fin and all(fin.get(k) is not None for k, _ in KEYS):
            recs[r["pair"]] = fin
    return d, recs


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before", required=True)
    ap.add_argument("--after", required=True)
    ap.add_argument("--before-label", default="before")
    ap.add_argument("--after-label", default="after")
    ap.add_argument("--out")
    ap.add_argument("--changed-only", action="store_true",
                    help="per-pair rows only where a figure changed by more than 1e-4")
    a = ap.parse_args()
    db, b = load(a.before)
    da, f = load(a.after)
    if db.get("set") != da.get("set"):
        sys.exit(f"error: the runs are of different sets ({db.get('set')} and {da.get('set')})")
    common = [p for p in b if p in f]
    if not common:
        sys.exit("error: no pair is fully evaluated in both runs")
    cmd = "python3 scripts/quality_diff.py " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    out = [f"# Before/after on `{da.get('set')}`: {a.before_label} -> {a.after_label}", "",
           f"Written by `{cmd}`; do not edit by hand.", "",
           f"- before: commit `{db.get('commit')}`, binary `{db.get('flowmatch')}`, run {db.get('started')}",
           f"- after: commit `{da.get('commit')}`, binary `{da.get('flowmatch')}`, run {da.get('started')}",
           f"- pairs fully evaluated in both: {len(common)} (before {len(b)}, after {len(f)})", "",
           "Mean over those pairs (eval_map, final map):", "",
           "| figure | " + a.before_label + " | " + a.after_label + " | change |", "|---|---|---|---|"]
    for k, name in KEYS:
        mb = sum(b[p][k] for p in common) / len(common)
        ma = sum(f[p][k] for p in common) / len(common)
        rel = f"{(ma - mb) / mb * 100:+.1f}%" if mb > 0 else "–"
        out.append(f"| {name} | {mb:.4f} | {ma:.4f} | {rel} |")
    better = {k: sum(f[p][k] < b[p][k] - 1e-4 for p in common) for k, _ in KEYS}
    worse = {k: sum(f[p][k] > b[p][k] + 1e-4 for p in common) for k, _ in KEYS}
    out += ["", "Pairs better / worse by more than 1e-4: " + "; ".join(
        f"{name} {better[k]} / {worse[k]}" for k, name in KEYS), "",
        "| pair | mean error | stretch>5 | flipped faces |", "|---|---|---|---|"]
    for p in common:
        changed = any(abs(f[p][k] - b[p][k]) > 1e-4 for k, _ in KEYS)
        if a.changed_only and not changed:
            continue
        out.append(f"| {p} | " + " | ".join(f"{b[p][k]:.4f} -> {f[p][k]:.4f}" for k, _ in KEYS) + " |")
    text = "\n".join(out) + "\n"
    if a.out:
        os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
        with open(a.out, "w") as fo:
            fo.write(text)
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main()
