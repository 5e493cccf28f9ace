#!/usr/bin/env python3
"""Match quality of `flowmatch match` against pyFM's ZoomOut, both judged by the independent
evaluator, on the benchmark sets of issue 13; writes docs/results/quality.md.

USAGE
  python3 scripts/quality_report.py --flowmatch BIN --data ../shared/data [--peers ../shared/peers] \
      [--sets scape71,tosca16,faust5,scape_cgt10,holes] [--pairs N] [--jobs 1] \
      [--geodesic heat|exact] [--max-points 1000] [--workdir /tmp/quality] [--out-dir docs/results]
  python3 scripts/quality_report.py --render-only [--out-dir docs/results]   # page from SET.json

SETS (pairs in this order; `--pairs N` keeps the first N of each set)
  scape71      all 71 pairs of scape/pairs_BIM71.txt, identity ground truth.
  tosca16      TOSCA-5k, the first 2 pairs of each class in test_pairs.txt (classes in file order),
               ordered round by round: the first pair of every class, then the second ones.
               Ground truth corres/A.vts, corres/B.vts, symmetric corres/B.sym.vts.
  faust5       FAUST-5k, the first 5 pairs of test_pairs.txt with both shapes in 080-089.
  faust_more   FAUST-5k, the other 5 such pairs (a held-out check: no constant was chosen on them).
  scape_cgt10  the first 10 SCAPE pairs with C = C_gt (scripts/cgt_distorted_t0.py) and BIM's T0
               (`flowmatch bim S T`), as scripts/refine_cgt_eval.py makes them.
  scape_res5   the first 5 SCAPE pairs with the target subdivided once (1-to-4 midpoint, ~50k
               vertices; generated in WORKDIR/res_generated): a pair of different resolutions. The
               subdivision keeps the target's 12500 vertices first, so the ground truth is the
               identity on the source's vertex ids (written as .vts files, no symmetric one).
  holes        TOSCA-5k victoria0 -> victoria10 (3 boundary loops) and a generated ellipsoid with
               two holes (scripts/icosphere.py level 4, faces deleted) matched to a rescaled copy:
               only flowmatch; the check is that it runs and its map is valid (the evaluator's
               figures are shown for information).

PER PAIR (each step cached in WORKDIR; a rerun skips a step whose key is unchanged: binary
sha256, peer script sha256, arguments, evaluator options)
  1. `flowmatch match S T --ground-truth GT --out W/match.json` (wall time measured here);
  2. `python3 PEERS/pyfm_baseline.py S T --k 150 --zoomout --out W/pyfm.json` (wall time);
  3. one `PEERS/eval_map.py` call on all maps of the pair (same evaluation points and options):
     flowmatch's final `map` (face/bary), its T0 and flow-only maps when the match JSON carries
     them (`maps.initial` / `maps.flow`, or `map_initial` / `map_flow`), pyFM's `map_zoomout`
     and, with an identity ground truth, the identity (the ground truth's own stretch and flips).
  When the stage maps are absent, the page still shows flowmatch's own per-stage figures
  (`metrics.initial`, `metrics.flow`, `metrics.refine`: its heat-method evaluator, not eval_map).

OUTPUT
  OUT_DIR/quality/SET.json (run header + per-pair records) and OUT_DIR/quality.md (rendered from
  every SET.json present, so sets run separately end up on one page).
"""
import argparse, re
import concurrent.futures as cf
import datetime as dt
import hashlib
import json
import os
import shlex
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, HERE)  # scripts/icosphere.py

SETS = ["scape71", "tosca16", "faust5", "faust_more", "scape_cgt10", "scape_res5", "holes"]
TOOL_HINT = "pip install pyfmaps pygeodesic   (see ../shared/peers/README.md)"


class StepError(Exception):
    pass


# ----------------------------------------------------------------------------- small helpers

def repo_relative(text):
    """Absolute paths in `text` rewritten relative to the repository, so that the page names no
    machine's folders (the data and binaries are arguments)."""
    return re.sub(r"(?<![\w.])/[^\s`'\"]+", lambda m: os.path.relpath(m.group(0), REPO), text)

def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def key_of(obj):
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def loadavg():
    with open("/proc/loadavg") as f:
        return [float(x) for x in f.read().split()[:3]]


def now():
    return dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def off_counts(path):
    """(vertices, faces) from an OFF header."""
    with open(path) as f:
        toks = []
        for line in f:
            line = line.split("#")[0].strip()
            if line:
                toks += line.split()
            if len(toks) >= 3:
                break
    rest = toks[1:] if toks[0] == "OFF" else [toks[0][3:]] + toks[1:]
    return int(rest[0]), int(rest[1])


def cached_step(workdir, name, key, outputs, fn):
    """Run fn() unless WORKDIR/name.meta.json holds `key` and every output exists.
    Returns the meta dict (seconds, when, load) of the run that made the outputs."""
    meta_path = os.path.join(workdir, name + ".meta.json")
    if os.path.exists(meta_path) and all(os.path.exists(o) for o in outputs):
        with open(meta_path) as f:
            meta = json.load(f)
        if meta.get("key") == key:
            meta["cached"] = True
            return meta
    for o in outputs:
        if os.path.exists(o):
            os.remove(o)
    meta = {"key": key, "when": now(), "load_start": loadavg()}
    t = time.perf_counter()
    fn()
    meta["seconds"] = round(time.perf_counter() - t, 3)
    meta["load_end"] = loadavg()
    with open(meta_path, "w") as f:
        json.dump(meta, f)
    meta["cached"] = False
    return meta


def run(cmd, log, timeout, env=None):
    """Run cmd, stdout+stderr to log; StepError with the last stderr line on failure."""
    tool = os.path.basename(cmd[1] if cmd[0] == sys.executable else cmd[0])
    with open(log, "w") as lf:
        lf.write("$ " + shlex.join(cmd) + "\n")
        lf.flush()
        try:
            r = subprocess.run(cmd, stdout=lf, stderr=subprocess.PIPE, text=True, timeout=timeout,
                               env=dict(os.environ, **env) if env else None)
        except subprocess.TimeoutExpired:
            raise StepError(f"{tool}: timed out after {timeout} s")
        lf.write(r.stderr)
    if r.returncode != 0:
        lines = [l for l in r.stderr.splitlines() if l.strip()]
        raise StepError(f"{tool} exit {r.returncode}: " + (lines[-1].strip() if lines else "(no message)"))


# ----------------------------------------------------------------------------- the sets
def pair_list(path):
    with open(path) as f:
        return [l.split() for l in f if l.strip()]


def make_sets(a, names):
    """-> {set: [pair dict]} for the requested sets (before --pairs)."""
    d = a.data
    out = {}
    scape = os.path.join(d, "scape")
    scape_mesh = lambda n: os.path.join(scape, "Meshes", n + ".off")
    t5 = os.path.join(d, "tosca-5k", "vtx_5k")
    f5 = os.path.join(d, "faust-5k", "vtx_5k")

    def vts_pair(root, s, t, kind="standard"):
        c = os.path.join(root, "corres")
        gt = [os.path.join(c, s + ".vts"), os.path.join(c, t + ".vts"), os.path.join(c, t + ".sym.vts")]
        return {"name": f"{s}->{t}", "kind": kind, "source": os.path.join(root, s + ".off"),
                "target": os.path.join(root, t + ".off"), "gt": {"vts": gt}}

    if "scape71" in names or "scape_cgt10" in names:
        pairs = pair_list(os.path.join(scape, "pairs_BIM71.txt"))
        mk = lambda s, t, kind: {"name": f"{s}->{t}", "kind": kind, "source": scape_mesh(s),
                                 "target": scape_mesh(t), "gt": {"identity": True}}
        if "scape71" in names:
            out["scape71"] = [mk(s, t, "standard") for s, t in pairs]
        if "scape_cgt10" in names:
            out["scape_cgt10"] = [mk(s, t, "cgt") for s, t in pairs[:10]]
    if "scape_res5" in names:
        gen = os.path.join(a.workdir, "res_generated")
        ident = os.path.join(gen, "identity_12500.vts")
        out["scape_res5"] = [
            {"name": f"{s}->{t}_sub1", "kind": "standard", "source": scape_mesh(s),
             "target": os.path.join(gen, t + "_sub1.off"), "gt": {"vts": [ident, ident]},
             "subdivide": {"mesh": scape_mesh(t), "out": os.path.join(gen, t + "_sub1.off"), "vts": ident}}
            for s, t in pair_list(os.path.join(scape, "pairs_BIM71.txt"))[:5]]
    if "tosca16" in names:
        by_class = {}
        for s, t in pair_list(os.path.join(d, "tosca-5k", "test_pairs.txt")):
            by_class.setdefault(s.rstrip("0123456789"), []).append((s, t))
        rounds = [[v[i] for v in by_class.values() if len(v) > i] for i in range(2)]
        out["tosca16"] = [vts_pair(t5, s, t) for r in rounds for s, t in r]
    if "faust5" in names or "faust_more" in names:
        inside = lambda n: n.startswith("tr_reg_08") and len(n) == 10
        pairs = [p for p in pair_list(os.path.join(d, "faust-5k", "test_pairs.txt"))
                 if inside(p[0]) and inside(p[1])]
        if "faust5" in names:
            out["faust5"] = [vts_pair(f5, s, t) for s, t in pairs[:5]]
        if "faust_more" in names:
            out["faust_more"] = [vts_pair(f5, s, t) for s, t in pairs[5:]]
    if "holes" in names:
        gen = os.path.join(a.workdir, "holes_generated")
        out["holes"] = [vts_pair(t5, "victoria0", "victoria10", "holes"),
                        {"name": "ellipsoid_2holes->rescaled", "kind": "holes", "generated": gen,
                         "source": os.path.join(gen, "source.off"),
                         "target": os.path.join(gen, "target.off"), "gt": {"identity": True}}]
    return out


def write_subdivided(spec):
    """spec["mesh"] (OFF) subdivided once, 1-to-4 at edge midpoints, to spec["out"]: the original
    vertices keep their ids, each edge's midpoint is appended in first-seen order. spec["vts"]:
    the 1-based identity on the original vertex ids (the ground truth of the pair)."""
    if os.path.exists(spec["out"]) and os.path.exists(spec["vts"]):
        return
    tok = open(spec["mesh"]).read().split()
    if tok[0] != "OFF":
        raise StepError(f"{spec['mesh']}: not an OFF file")
    nv, nf = int(tok[1]), int(tok[2])
    vals = tok[4:]
    verts = [[float(x) for x in vals[3 * i:3 * i + 3]] for i in range(nv)]
    faces = [[int(x) for x in vals[3 * nv + 4 * j + 1:3 * nv + 4 * j + 4]] for j in range(nf)]
    mid = {}

    def m(a, b):
        key = (min(a, b), max(a, b))
        if key not in mid:
            mid[key] = len(verts)
            verts.append([(verts[a][k] + verts[b][k]) / 2 for k in range(3)])
        return mid[key]
    out_faces = []
    for a, b, c in faces:
        ab, bc, ca = m(a, b), m(b, c), m(c, a)
        out_faces += [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
    os.makedirs(os.path.dirname(spec["out"]), exist_ok=True)
    lines = ["OFF", f"{len(verts)} {len(out_faces)} 0"]
    lines += [" ".join(f"{x:.9g}" for x in v) for v in verts]
    lines += ["3 " + " ".join(map(str, f)) for f in out_faces]
    tmp = spec["out"] + ".tmp"
    with open(tmp, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    os.replace(tmp, spec["out"])
    with open(spec["vts"] + ".tmp", "w") as fh:
        fh.write("\n".join(str(i + 1) for i in range(nv)) + "\n")
    os.replace(spec["vts"] + ".tmp", spec["vts"])


def write_holed_ellipsoids(folder):
    """Two meshes with one connectivity (identity ground truth): an icosphere of level 4 scaled
    to an ellipsoid, with the faces of two spherical caps deleted (two boundary loops), and the
    same with other axes. Vertices the deleted faces orphan are removed and ids compacted."""
    import icosphere
    import math
    verts, faces = icosphere.icosphere(4)
    caps = [((0.0, 0.0, 1.0), 0.30), ((0.6, -0.8, 0.0), 0.22)]
    keep = []
    for f in faces:
        c = [sum(verts[i][k] for i in f) / 3 for k in range(3)]
        n = math.sqrt(sum(x * x for x in c))
        ang = lambda d: math.acos(max(-1.0, min(1.0, sum(ci * di for ci, di in zip(c, d)) / n)))
        if all(ang(d) > r for d, r in caps):
            keep.append(f)
    used = sorted({i for f in keep for i in f})
    new_id = {old: j for j, old in enumerate(used)}
    os.makedirs(folder, exist_ok=True)
    for name, scale in (("source", (1.0, 0.7, 0.5)), ("target", (1.15, 0.6, 0.55))):
        lines = ["OFF", f"{len(used)} {len(keep)} 0"]
        lines += [" ".join(f"{verts[i][k] * scale[k]:.9g}" for k in range(3)) for i in used]
        lines += ["3 " + " ".join(str(new_id[i]) for i in f) for f in keep]
        with open(os.path.join(folder, name + ".off"), "w") as fh:
            fh.write("\n".join(lines) + "\n")


# ----------------------------------------------------------------------------- one pair
STAGE_KEYS = {"t0": [("maps", "initial"), ("map_initial",)], "flow": [("maps", "flow"), ("map_flow",)]}


def dig(obj, path):
    for p in path:
        if isinstance(obj, list) and isinstance(p, int) and -len(obj) <= p < len(obj):
            obj = obj[p]
        elif isinstance(obj, dict) and p in obj:
            obj = obj[p]
        else:
            return None
    return obj


def surface_map(m):
    """A {face, bary} or {vertex} or list map of the match JSON in an eval_map format, or None."""
    if isinstance(m, dict) and "face" in m and "bary" in m:
        return {"face": m["face"], "bary": m["bary"]}
    if isinstance(m, dict) and "vertex" in m:
        return m["vertex"]
    if isinstance(m, list):
        return m
    return None


def check_map(res, n_src, n_tgt_faces):
    """Validity of the final map: one point per source vertex, faces in range, barycentric
    weights finite, >= -1e-9 and summing to 1 within 1e-6. -> (ok, message)."""
    face, bary = dig(res, ("map", "face")) or [], dig(res, ("map", "bary")) or []
    if len(face) != n_src or len(bary) != n_src:
        return False, f"{len(face)} faces / {len(bary)} barycentric triples for {n_src} source vertices"
    bad_f = sum(1 for f in face if not 0 <= f < n_tgt_faces)
    bad_b = sum(1 for b in bary if len(b) != 3 or abs(sum(b) - 1) > 1e-6
                or not all(-1e-9 <= x <= 1 + 1e-9 for x in b))
    if bad_f or bad_b:
        return False, f"{bad_f} faces out of range, {bad_b} invalid barycentric triples"
    return True, f"{n_src} points, faces in range, barycentric weights valid"


def own_metrics(res):
    """flowmatch's own per-stage figures: {stage: (mean, stretch>5, flipped)}."""
    out = {}
    for stage in ("initial", "flow", "refine"):
        m = dig(res, ("metrics", stage))
        if isinstance(m, dict):
            out[stage] = {"mean": dig(m, ("geodesic_error", "mean")),
                          "sym_mean": dig(m, ("geodesic_error", "allowing_flips", "mean")),
                          "stretch5": dig(m, ("edge_stretch", "frac_above_5")),
                          "flipped": dig(m, ("area_ratio", "frac_flipped"))}
    return out


def summarise_eval(r):
    c = r.get("continuity", {})
    return {"mean": r.get("mean"), "median": r.get("median"), "lt005": r.get("frac_lt_0.05"),
            "sym_mean": dig(r, ("sym", "mean")), "stretch5": c.get("frac_edge_stretch_gt5"),
            "stretch_p99": c.get("edge_stretch_p99"), "flipped": c.get("frac_faces_flipped"),
            "collapsed": c.get("frac_faces_collapsed"), "unreachable": r.get("n_unreachable")}


def flowmatch_step(p, w, ctx, rec, maps):
    a, fm = ctx["args"], ctx["args"].flowmatch
    S, T = p["source"], p["target"]
    n_src, _ = off_counts(S)
    n_tgt_v, n_tgt_f = off_counts(T)
    gt = ":".join(p["gt"]["vts"]) if "vts" in p["gt"] else "identity"
    extra = []
    if p["kind"] == "cgt":  # C_gt and BIM's T0, as scripts/refine_cgt_eval.py makes them
        prep = os.path.join(w, "cgt")
        c_gt, bim = os.path.join(prep, "C_gt.npy"), os.path.join(prep, "bim.json")
        key = key_of([ctx["flowmatch_sha"], sha256(os.path.join(HERE, "cgt_distorted_t0.py")), S, T, a.k])
        m = cached_step(w, "prep", key, [c_gt, bim], lambda: (
            run([sys.executable, os.path.join(HERE, "cgt_distorted_t0.py"), "--flowmatch", fm, "--source", S,
                 "--target", T, "--k", str(a.k), "--out-dir", prep], os.path.join(w, "prep_cgt.log"), a.timeout),
            run([fm, "bim", S, T, "--k", str(a.k), "--out", bim], os.path.join(w, "prep_bim.log"), a.timeout)))
        rec["prep_seconds"] = m["seconds"]
        extra = ["--init", bim, "--fmap", c_gt]
    out = os.path.join(w, "match.json")
    opts = a.cgt_options if p["kind"] == "cgt" and a.cgt_options else a.match_options
    extra += ["--options", opts] if opts else []
    cmd = [fm, "match", S, T, "--k", str(a.k)] + extra + ["--ground-truth", gt, "--out", out]
    m = cached_step(w, "match", key_of([ctx["flowmatch_sha"], cmd[1:]]), [out],
                    lambda: run(cmd, os.path.join(w, "match.log"), a.timeout))
    with open(out) as f:
        res = json.load(f)
    rec["flowmatch"] = {"seconds": m["seconds"], "cached": m["cached"], "when": m["when"],
                        "load": m["load_start"], "timings_s": res.get("timings_s"),
                        "warnings": res.get("warnings", []), "own": own_metrics(res),
                        "objective": {k: dig(res, ("objective", k)) for k in ("initial", "final")}}
    ok, msg = check_map(res, n_src, dig(res, ("target", "faces")) or 0)
    rec["map_check"] = {"ok": ok, "message": msg}
    if not ok:
        raise StepError("flowmatch map invalid: " + msg)
    if dig(res, ("source", "vertices")) != n_src or dig(res, ("target", "vertices")) != n_tgt_v:
        raise StepError("validation removed vertices: the result's ids are not the files' (not evaluated)")
    # faces removed from the target: face ids are the cleaned mesh's, vertex ids still the file's
    as_vertex = dig(res, ("target", "faces")) != n_tgt_f
    if as_vertex:
        rec["note"] = "target faces cleaned by validation: flowmatch's maps evaluated as nearest-vertex maps"
    pick = (lambda m: m.get("vertex") if isinstance(m, dict) else m) if as_vertex else surface_map
    maps["map_final"] = pick(res["map"])
    for label, paths in STAGE_KEYS.items():
        for path in paths:
            sm = dig(res, path)
            if sm is not None and pick(sm) is not None:
                maps["map_" + label] = pick(sm)
                break
    if "identity" in p["gt"]:  # the ground truth's own stretch and flip level
        maps["map_gt"] = list(range(n_src))


def pyfm_step(p, ctx, rec, maps):
    """pyFM ZoomOut, cached per mesh pair (shared between sets)."""
    a = ctx["args"]
    pw = os.path.join(a.workdir, "pyfm")
    os.makedirs(pw, exist_ok=True)
    stem = os.path.basename(p["source"])[:-4] + "__" + os.path.basename(p["target"])[:-4] + "_" + \
        key_of([p["source"], p["target"]])[:6]
    out = os.path.join(pw, stem + ".json")
    cmd = [sys.executable, ctx["pyfm"], p["source"], p["target"], "--k", str(a.k), "--zoomout", "--out", out]
    key = key_of([ctx["pyfm_sha"], cmd[2:]] + ([a.peer_threads] if a.peer_threads else []))
    m = cached_step(pw, stem, key, [out],
                    lambda: run(cmd, os.path.join(pw, stem + ".log"), a.timeout, ctx["peer_env"]))
    with open(out) as f:
        pr = json.load(f)
    rec["pyfm"] = {"seconds": m["seconds"], "cached": m["cached"], "when": m["when"],
                   "load": m["load_start"], "timings_s": pr.get("timings_s")}
    maps["map_zoomout"] = pr["map_zoomout"]


def eval_step(p, w, ctx, rec, maps):
    a = ctx["args"]
    g = p["gt"]
    gt = (["--gt-vts", g["vts"][0], g["vts"][1]] + (["--gt-sym", g["vts"][2]] if len(g["vts"]) > 2 else [])
          if "vts" in g else ["--gt", "identity"])
    maps_json, out = os.path.join(w, "maps.json"), os.path.join(w, "eval.json")
    with open(maps_json, "w") as f:
        json.dump(maps, f)
    cmd = [sys.executable, ctx["eval"], "--source", p["source"], "--target", p["target"], "--pred", maps_json] + \
        gt + ["--max-points", str(a.max_points), "--geodesic", a.geodesic, "--jobs", str(a.eval_jobs), "--out", out]
    key = key_of([ctx["eval_sha"], sha256(maps_json), cmd[2:]])
    m = cached_step(w, "eval", key, [out], lambda: run(cmd, os.path.join(w, "eval.log"), a.timeout))
    with open(out) as f:
        ev = json.load(f)
    rec["eval_seconds"] = m["seconds"]
    rec["eval"] = {k[4:]: summarise_eval(v) for k, v in ev["results"].items()}


def process_pair(set_name, p, ctx):
    """flowmatch, pyFM (not for `holes`) and the evaluator on one pair; each failure is recorded
    and the other steps still run (the evaluator on the maps there are)."""
    w = os.path.join(ctx["args"].workdir, set_name, p["name"].replace("->", "__"))
    os.makedirs(w, exist_ok=True)
    rec = {"pair": p["name"], "source": p["source"], "target": p["target"], "errors": [],
           "load_start": loadavg(), "started": now()}
    maps = {}
    steps = [("generate", lambda: write_holed_ellipsoids(p["generated"]) if p.get("generated") else
              write_subdivided(p["subdivide"]) if p.get("subdivide") else None),
             ("flowmatch", lambda: flowmatch_step(p, w, ctx, rec, maps))]
    peer = p["kind"] != "holes" and set_name not in ctx["args"].no_peer
    if peer:
        steps.append(("pyFM", lambda: pyfm_step(p, ctx, rec, maps)))
    steps.append(("eval_map", lambda: eval_step(p, w, ctx, rec, maps) if maps else None))
    for name, fn in steps:
        try:
            fn()
        except StepError as e:
            rec["errors"].append(str(e))
        except (OSError, ValueError, KeyError, TypeError) as e:
            rec["errors"].append(f"{name}: {type(e).__name__}: {e}")
    need = {"final"} | ({"zoomout"} if peer else set())
    rec["status"] = "ok" if not rec["errors"] and need <= set(rec.get("eval", {})) else "failed"
    rec["load_end"] = loadavg()
    return rec


# ----------------------------------------------------------------------------- the page
SET_TITLES = {
    "scape71": "SCAPE, all 71 pairs of `scape/pairs_BIM71.txt`, identity ground truth",
    "tosca16": "TOSCA-5k, the first 2 test pairs of each of the 8 classes (`tosca-5k/test_pairs.txt`; "
               "first pair of every class, then the second ones), dense `.vts` ground truth",
    "faust5": "FAUST-5k, the first 5 test pairs with both shapes in 080–089, dense `.vts` ground truth",
    "faust_more": "FAUST-5k, the other 5 test pairs with both shapes in 080–089 (held out: no constant was chosen on them), dense `.vts` ground truth",
    "scape_cgt10": "SCAPE, first 10 pairs, C = C_gt (`scripts/cgt_distorted_t0.py`) and BIM's T0 "
                   "(`flowmatch bim S T`) given to `match --init --fmap`",
    "scape_res5": "SCAPE, first 5 pairs, target subdivided once (1-to-4 midpoint, ~50k vertices): pairs of "
                  "different resolution, identity ground truth on the source's vertex ids",
    "holes": "meshes with holes: TOSCA-5k victoria0 → victoria10 (3 boundary loops) and a generated "
             "ellipsoid with 2 holes → a rescaled copy (identity ground truth); flowmatch only",
}
COLS = [("mean", "mean error"), ("sym_mean", "sym. error"), ("stretch5", "stretch>5"),
        ("flipped", "flipped faces"), ("seconds", "seconds")]
LT_ZO = ("< ZoomOut", lambda v, zo, gt: zo is not None and v < zo)
GT15 = ("≤ 1.5 × ground truth's", lambda v, zo, gt: gt is not None and v <= 1.5 * gt)
TARGETS = {  # issue 13 "Must show", for flowmatch's final map
    "scape71": {"mean": ("≤ 0.020", lambda v, zo, gt: v <= 0.020),
                "stretch5": ("≤ 0.002", lambda v, zo, gt: v <= 0.002),
                "flipped": ("≤ 0.005", lambda v, zo, gt: v <= 0.005), "seconds": LT_ZO},
    "tosca16": {"mean": LT_ZO, "stretch5": LT_ZO, "flipped": LT_ZO},
    "faust5": {"mean": LT_ZO, "stretch5": LT_ZO, "flipped": LT_ZO},
    "faust_more": {"mean": LT_ZO, "stretch5": LT_ZO, "flipped": LT_ZO},
    "scape_cgt10": {"mean": ("≤ 0.005", lambda v, zo, gt: v <= 0.005), "stretch5": GT15, "flipped": GT15},
    "scape_res5": {"mean": LT_ZO, "stretch5": LT_ZO, "flipped": LT_ZO},
    "holes": {},
}
METHODS = [("final", "flowmatch, final map"), ("flow", "flowmatch, flow only"), ("t0", "flowmatch, T0"),
           ("zoomout", "pyFM ZoomOut"), ("gt", "ground truth (identity)")]


def fmt(v, nd=4):
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    return f"{v:.{nd}f}" if abs(v) < 1000 else f"{v:.0f}"


def mean(xs):
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def value(r, method, col):
    if col != "seconds":
        return dig(r, ("eval", method, col))
    return dig(r, ({"final": "flowmatch", "zoomout": "pyfm"}.get(method), "seconds"))


def set_section(d):
    s, recs = d["set"], d["records"]
    sym = s in ("tosca16", "faust5", "faust_more") or (s == "holes")
    cols = [c for c in COLS if c[0] != "sym_mean" or sym]
    ok = [r for r in recs if r["status"] == "ok"]
    fm_ran = sum(1 for r in recs if "flowmatch" in r)
    py_ran = sum(1 for r in recs if "pyfm" in r)
    cached = [sum(1 for r in recs if dig(r, (t, "cached"))) for t in ("flowmatch", "pyfm")]
    made = [dig(r, (t, "when")) for r in recs for t in ("flowmatch", "pyfm") if dig(r, (t, "when"))]
    ev = d["evaluator"]
    load = lambda l: " / ".join(f"{x:.2f}" for x in l)
    L = [f"## {s}: {SET_TITLES[s]}", "",
         f"- Command: `{repo_relative(d['command'])}`",
         f"- flowmatch commit `{d['commit']}`{' (uncommitted changes)' if d['dirty'] else ''}, binary "
         f"`{repo_relative(d['flowmatch'])}` sha256 `{d['flowmatch_sha256'][:12]}`; k = {d['k']}; `--options` "
         + (f"`{d['match_options']}`" if d.get("match_options") else "none (defaults)") + f"; jobs = {d['jobs']}",
         f"- Evaluator: `{os.path.basename(ev['script'])} --geodesic {ev['geodesic']} --max-points "
         f"{ev['max_points']}`, one call per pair on all of its maps; pyFM: `pyfm_baseline.py S T "
         f"{d['pyfm']['args']}`" + (f" with {d['pyfm']['blas_threads']} BLAS thread(s)"
                                    if dig(d, ("pyfm", "blas_threads")) else ""),
         f"- Run {d['started']} – {d['finished']}, load average (1/5/15 min) {load(d['load_start'])} at start, "
         f"{load(d['load_end'])} at end; from the cache: {cached[0]} flowmatch and {cached[1]} pyFM runs (their "
         "own time and load are in the per-pair table and SET.json)"
         + (f"; flowmatch/pyFM runs started {min(made)} – {max(made)}" if made else ""),
         ("- **Partial run**, pairs: " if len(recs) < d["pairs_in_set"] else "- Pairs: ")
         + f"{len(recs)} of {d['pairs_in_set']} in the set; flowmatch ran {fm_ran}, failed "
         f"{len(recs) - fm_ran}" + ("" if s == "holes" else "; pyFM not run (`--no-peer`)" if d.get("no_peer")
                                    else f"; pyFM ran {py_ran}, failed {len(recs) - py_ran}")
         + f"; fully evaluated {len(ok)}", ""]
    if s == "holes":
        L += ["| pair | runs | map valid | mean error | sym. error | stretch>5 | flipped | seconds | warnings |",
              "|---|---|---|---|---|---|---|---|---|"]
        for r in recs:
            e = dig(r, ("eval", "final")) or {}
            w = [x for x in dig(r, ("flowmatch", "warnings")) or [] if "hole" in x or "cap" in x or "boundary" in x]
            L.append(f"| {r['pair']} | {fmt('flowmatch' in r)} | "
                     f"{fmt(dig(r, ('map_check', 'ok')))}: {dig(r, ('map_check', 'message')) or '–'} | "
                     f"{fmt(e.get('mean'))} | {fmt(e.get('sym_mean'))} | {fmt(e.get('stretch5'))} | "
                     f"{fmt(e.get('flipped'))} | {fmt(dig(r, ('flowmatch', 'seconds')), 1)} | "
                     f"{'; '.join(w)[:300] or '–'} |")
    else:
        methods = [(m, n) for m, n in METHODS if ok and all(m in r.get("eval", {}) for r in ok)]
        tg = TARGETS[s]
        L += [f"Mean over the {len(ok)} fully evaluated pairs (eval_map on every map):", "",
              "| map | " + " | ".join(n for _, n in cols) + " |", "|---|" + "---|" * len(cols)]
        avg = {m: {c: mean([value(r, m, c) for r in ok]) for c, _ in cols} for m, _ in methods}
        for m, n in methods:
            L.append(f"| {n} | " + " | ".join(fmt(avg[m][c], 1 if c == "seconds" else 4) for c, _ in cols) + " |")
        if "final" in avg and "zoomout" in avg:
            rat = [avg["final"][c] / avg["zoomout"][c] if avg["final"][c] is not None and avg["zoomout"][c]
                   else None for c, _ in cols]
            L.append("| ratio final / ZoomOut | " + " | ".join(fmt(x, 2) for x in rat) + " |")
        if tg and "final" in avg:
            L.append("| issue 13 target (final map) | "
                     + " | ".join(tg[c][0] if c in tg else "" for c, _ in cols) + " |")
            met = [fmt(tg[c][1](avg["final"][c], dig(avg, ("zoomout", c)), dig(avg, ("gt", c))))
                   if c in tg and avg["final"][c] is not None else "" for c, _ in cols]
            L.append("| target met | " + " | ".join(met) + " |")
        stages = [("initial", "T0"), ("flow", "flow"), ("refine", "refined (final)")]
        own = [r for r in recs if "flowmatch" in r]
        L += ["", f"flowmatch's own per-stage metrics (`metrics.*` of the match JSON: its heat-method "
                  f"evaluator, 500 points; flips by `area_ratio.frac_flipped`), mean over {len(own)} pairs:", "",
              "| stage | mean error | sym. error | stretch>5 | flipped faces |", "|---|---|---|---|---|"]
        for st, n in stages:
            vals = [dig(r, ("flowmatch", "own", st)) for r in own]
            if any(vals):
                L.append(f"| {n} | " + " | ".join(fmt(mean([dig(v, (c,)) for v in vals if v]))
                                               for c in ("mean", "sym_mean", "stretch5", "flipped")) + " |")
        extra = [m for m in ("t0", "flow") if any(m in r.get("eval", {}) for r in ok)]
        L += ["", "Per pair (eval_map; T0 / flow columns only when the match JSON carries those maps):", "",
              "| pair | final mean | ZoomOut mean | " + ("final / ZO sym. | " if sym else "")
              + "".join(f"{m} mean | " for m in extra) + "stretch>5 final / ZO | flipped final / ZO | "
              "flowmatch s | pyFM s | load fm / pyFM | status |", "|---|" + "---|" * (8 + sym + len(extra))]
        for r in recs:
            g = lambda m, c: dig(r, ("eval", m, c))
            L.append(f"| {r['pair']} | {fmt(g('final', 'mean'))} | {fmt(g('zoomout', 'mean'))} | "
                     + (f"{fmt(g('final', 'sym_mean'))} / {fmt(g('zoomout', 'sym_mean'))} | " if sym else "")
                     + "".join(f"{fmt(g(m, 'mean'))} | " for m in extra)
                     + f"{fmt(g('final', 'stretch5'))} / {fmt(g('zoomout', 'stretch5'))} | "
                     f"{fmt(g('final', 'flipped'))} / {fmt(g('zoomout', 'flipped'))} | "
                     f"{fmt(dig(r, ('flowmatch', 'seconds')), 1)} | {fmt(dig(r, ('pyfm', 'seconds')), 1)} | "
                     f"{fmt(dig(r, ('flowmatch', 'load', 0)), 1)} / {fmt(dig(r, ('pyfm', 'load', 0)), 1)} | "
                     f"{r['status']} |")
    fails = [r for r in recs if r["errors"]]
    if fails:
        L += ["", "Failures:", ""] + [f"- {r['pair']}: {'; '.join(r['errors'])}" for r in fails]
    notes = [r for r in recs if r.get("note")]
    if notes:
        L += ["", "Notes:", ""] + [f"- {r['pair']}: {r['note']}" for r in notes]
    return L + [""]


def write_page(out_dir, page):
    found = {s: os.path.join(out_dir, "quality", s + ".json") for s in SETS}
    L = ["# Match quality: flowmatch against pyFM ZoomOut (issue 13)", "",
         "Written by `scripts/quality_report.py` from `docs/results/quality/SET.json` (raw per-pair "
         "records); do not edit by hand. Per pair, in one invocation: `flowmatch match S T "
         "--ground-truth GT --out ...` (timed), `../shared/peers/pyfm_baseline.py S T --k 150 --zoomout` "
         "(timed) and one call of the independent evaluator `../shared/peers/eval_map.py` on all of "
         "the pair's maps (the same evaluation points and options for every map).", "",
         "Figures (each the mean over pairs): mean error = mean geodesic error / sqrt(target area) at "
         "the evaluator's points (surface points snapped to their face's nearest vertex); sym. error = "
         "per point min(direct, symmetric ground truth); stretch>5 = fraction of source edges stretched "
         "more than 5x; flipped faces = fraction of source faces whose image faces against the target "
         "(`frac_faces_flipped`); seconds = wall time of the `flowmatch match` call (its own metrics "
         "stage included) and of `pyfm_baseline.py --zoomout` (Python start-up and eigenbases "
         "included), measured by the script. Timings mean something only at load < 1.5.", ""]
    missing = []
    for s, path in found.items():
        if os.path.exists(path):
            with open(path) as f:
                L += set_section(json.load(f))
        else:
            missing.append(s)
    if missing:
        L += ["Not run yet: " + ", ".join(f"`{s}`" for s in missing) + ".", ""]
    with open(page, "w") as f:
        f.write("\n".join(L))


# ----------------------------------------------------------------------------- driver
def check_tools(a, sets):
    missing = []
    if not (os.path.isfile(a.flowmatch) and os.access(a.flowmatch, os.X_OK)):
        missing.append(f"flowmatch binary {a.flowmatch!r} (build: cargo build --release)")
    for name in ("pyfm_baseline.py", "eval_map.py"):
        if not os.path.isfile(os.path.join(a.peers, name)):
            missing.append(f"{os.path.join(a.peers, name)} (--peers DIR)")
    mods = ["numpy", "scipy", "potpourri3d" if a.geodesic == "heat" else "pygeodesic"]
    if set(sets) - {"holes"}:
        mods.append("pyFM")
    for mod in mods:
        r = subprocess.run([sys.executable, "-c", f"import {mod}"], capture_output=True)
        if r.returncode != 0:
            missing.append(f"python module {mod} ({TOOL_HINT})")
    for s in sets:
        sub = {"faust5": "faust-5k", "faust_more": "faust-5k", "tosca16": "tosca-5k", "holes": "tosca-5k"}.get(s, "scape")
        folder = os.path.join(a.data, sub)
        if not os.path.isdir(folder):
            missing.append(f"data folder {folder} (--data DIR)")
    if missing:
        sys.exit("quality_report.py: missing:\n  " + "\n  ".join(sorted(set(missing))))


def git(*args):
    r = subprocess.run(["git", "-C", REPO] + list(args), capture_output=True, text=True)
    return r.stdout.strip() if r.returncode == 0 else "?"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--flowmatch", help="release binary of flowmatch")
    ap.add_argument("--data", help="folder with scape/, tosca-5k/, faust-5k/")
    ap.add_argument("--peers", help="folder with pyfm_baseline.py and eval_map.py (default DATA/../peers)")
    ap.add_argument("--sets", default=",".join(SETS))
    ap.add_argument("--pairs", type=int, default=None, help="first N pairs of each set")
    ap.add_argument("--jobs", type=int, default=1, help="pairs run at once (the machine has 2 cores)")
    ap.add_argument("--geodesic", choices=["heat", "exact"], default="heat")
    ap.add_argument("--max-points", type=int, default=1000)
    ap.add_argument("--eval-jobs", type=int, default=1, help="eval_map --jobs (exact geodesics only)")
    ap.add_argument("--k", type=int, default=150)
    ap.add_argument("--no-peer", type=lambda v: set(filter(None, v.split(","))), default=set(),
                    help="sets run without pyFM (e.g. scape_cgt10, whose targets do not involve ZoomOut)")
    ap.add_argument("--match-options", default=None, help="JSON for `flowmatch match --options` (every set)")
    ap.add_argument("--cgt-options", default=None,
                    help="JSON for `match --options` in scape_cgt10 instead of --match-options, e.g. "
                         "'{\"refine\": {\"fixed_c\": true}}' (C is exact there)")
    ap.add_argument("--peer-threads", type=int, default=None,
                    help="BLAS threads of pyFM (OMP/OPENBLAS/MKL_NUM_THREADS; default: the library's)")
    ap.add_argument("--timeout", type=int, default=3600, help="seconds per tool call")
    ap.add_argument("--workdir", default="/tmp/quality")
    ap.add_argument("--out-dir", default=os.path.join(REPO, "docs", "results"))
    ap.add_argument("--commit", default=None,
                    help="the commit the --flowmatch binary was built from, recorded as a clean build "
                         "(default: this checkout's HEAD and whether it is dirty, read at each set's start)")
    ap.add_argument("--render-only", action="store_true", help="only rewrite quality.md from SET.json")
    a = ap.parse_args()
    page = os.path.join(a.out_dir, "quality.md")
    if a.render_only:
        write_page(a.out_dir, page)
        print(page)
        return
    if not a.flowmatch or not a.data:
        ap.error("--flowmatch and --data are required (or --render-only)")
    sets = [s.strip() for s in a.sets.split(",") if s.strip()]
    bad = [s for s in sets if s not in SETS]
    if bad:
        ap.error(f"unknown set(s) {bad}; choose from {SETS}")
    a.flowmatch = os.path.abspath(a.flowmatch)
    a.data = os.path.abspath(a.data)
    a.peers = os.path.abspath(a.peers or os.path.join(a.data, "..", "peers"))
    a.workdir = os.path.abspath(a.workdir)
    check_tools(a, sets)
    ctx = {"args": a, "flowmatch_sha": sha256(a.flowmatch),
           "pyfm": os.path.join(a.peers, "pyfm_baseline.py"), "eval": os.path.join(a.peers, "eval_map.py")}
    ctx["pyfm_sha"], ctx["eval_sha"] = sha256(ctx["pyfm"]), sha256(ctx["eval"])
    n = a.peer_threads
    ctx["peer_env"] = {v: str(n) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")} \
        if n else None
    all_pairs = make_sets(a, sets)
    os.makedirs(os.path.join(a.out_dir, "quality"), exist_ok=True)
    command = "python3 " + shlex.join([os.path.relpath(os.path.abspath(sys.argv[0]), REPO)] + sys.argv[1:])
    for s in sets:
        pairs = all_pairs[s][: a.pairs] if a.pairs else all_pairs[s]
        header = {"set": s, "command": command,
                  "commit": a.commit or git("rev-parse", "--short", "HEAD"),
                  "dirty": False if a.commit else bool(git("status", "--porcelain", "--untracked-files=no")),
                  "flowmatch": a.flowmatch, "flowmatch_sha256": ctx["flowmatch_sha"],
                  "evaluator": {"script": ctx["eval"], "geodesic": a.geodesic, "max_points": a.max_points},
                  "pyfm": {"script": ctx["pyfm"], "args": f"--k {a.k} --zoomout", "blas_threads": a.peer_threads},
                  "k": a.k,
                  "match_options": a.cgt_options if s == "scape_cgt10" and a.cgt_options else a.match_options,
                  "jobs": a.jobs, "no_peer": s in a.no_peer,
                  "pairs_in_set": len(all_pairs[s]), "pairs_run": len(pairs),
                  "started": now(), "load_start": loadavg()}
        print(f"[{s}] {len(pairs)} of {len(all_pairs[s])} pairs, load {header['load_start']}", flush=True)
        with cf.ThreadPoolExecutor(max_workers=max(1, a.jobs)) as ex:
            futs = [ex.submit(process_pair, s, p, ctx) for p in pairs]
            for fut in futs:
                r = fut.result()
                ev = r.get("eval", {})
                fin, zo = ev.get("final", {}), ev.get("zoomout", {})
                print(f"[{s}] {r['pair']}: {r['status']}"
                      + (f" final={fin.get('mean'):.4f}" if fin.get("mean") is not None else "")
                      + (f" zoomout={zo.get('mean'):.4f}" if zo.get("mean") is not None else "")
                      + (f" fm={r['flowmatch']['seconds']:.1f}s" if "flowmatch" in r else "")
                      + (f" pyfm={r['pyfm']['seconds']:.1f}s" if "pyfm" in r else "")
                      + (" " + "; ".join(r["errors"]) if r["errors"] else ""), flush=True)
        header["finished"], header["load_end"] = now(), loadavg()
        header["records"] = [f.result() for f in futs]
        with open(os.path.join(a.out_dir, "quality", s + ".json"), "w") as f:
            f.write(repo_relative(json.dumps(header, indent=1)))
        write_page(a.out_dir, page)
    print(page)


if __name__ == "__main__":
    main()
