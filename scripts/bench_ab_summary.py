#!/usr/bin/env python3
"""Median per figure of the runs scripts/bench_ab.sh wrote, old vs new, as a markdown table.
usage: python3 scripts/bench_ab_summary.py OUTDIR..."""
import glob, json, re, statistics, sys

rows = {}


def add(k, tag, v):
    rows.setdefault(k, {"old": [], "new": []})[tag].append(v)


for d in sys.argv[1:]:
    for f in glob.glob(d + "/flow-*.txt"):
        tag, t = f.split("/")[-1].split("-")[1], open(f).read()
        m = re.search(r"field basis: ([\d.]+) s, operators D_i: ([\d.]+) s", t)
        add("flow: field basis s", tag, float(m[1]))
        add("flow: operators D_i s", tag, float(m[2]))
        m = re.search(r"evaluations \(([\d.]+) ms each\)", t)
        add("flow: ms per evaluation", tag, float(m[1]))
        m = re.search(r"flow of (\d+) points: ([\d.]+) s", t)
        add(f"flow: tracing {m[1]} points s", tag, float(m[2]))
    for f in glob.glob(d + "/eigen-*.txt"):
        tag, j = f.split("/")[-1].split("-")[1], json.loads(open(f).read())["flowmatch"]
        add("eigen: min solve s (of 3)", tag, j["min_s"])
        add("eigen: factor s", tag, j["factor_s"])
        add("eigen: assemble s", tag, j["assemble_s"])
print("| figure | old (median) | new (median) | new / old | runs each |")
print("|---|---|---|---|---|")
for k, v in rows.items():
    o, n = statistics.median(v["old"]), statistics.median(v["new"])
    print(f"| {k} | {o:.4g} | {n:.4g} | {n / o:.3f} | {len(v['old'])} |")
