#!/usr/bin/env python3
"""Compare `flowmatch eval --per-point --max-error-points 0` errors with peers/eval_map.py on the
SAME evaluation points (eval_map's subset: default_rng(n_source).choice(P, 2000), sorted).

usage: compare_eval.py FLOWMATCH_OUT_DIR PEER_DIR PAIR [PAIR ...]   (PAIR = SRC_TGT)
PEER_DIR/PAIR.eval.json is eval_map.py's output for the same maps (keys map_nn -> ext_nn ...).
"""
import json, sys
import numpy as np

out, peer, pairs = sys.argv[1], sys.argv[2], sys.argv[3:]
worst = 0.0
print(f"{'pair':<22}{'map':<12}{'ours':>8}{'eval_map':>10}{'rel.diff':>10}")
for p in pairs:
    ours = json.load(open(f"{out}/pairs/{p}.points.json"))
    theirs = json.load(open(f"{peer}/{p}.eval.json"))
    meta = theirs["meta"]
    n, P, m = meta["n_source"], meta["n_gt_pairs"], meta["n_eval_points"]
    sel = np.sort(np.random.default_rng(n).choice(P, m, replace=False)) if P > m else np.arange(P)
    for key, r in theirs["results"].items():
        name = "ext_" + key[len("map_"):]
        o = ours[name]
        src = np.asarray(o["source_vertex"])
        err = np.asarray(o["error"])
        assert len(src) == P and (src == np.arange(P)).all(), "run eval with --max-error-points 0"
        mine = float(err[sel].mean())
        rel = (mine - r["mean"]) / r["mean"]
        worst = max(worst, abs(rel))
        print(f"{p:<22}{name:<12}{mine:>8.4f}{r['mean']:>10.4f}{rel:>+10.2%}")
print(f"largest relative difference: {worst:.2%}")
