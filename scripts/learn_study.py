#!/usr/bin/env python3
"""Supervised functional maps on the benchmark data (issue 14): learn D and Y_p with
`flowmatch learn`, report the C errors ||C - C*||_F of every validation pair at uniform weights
(plain Eq. 1) and learned ones, and for the first --flow-pairs validation pairs the flow's mean
geodesic error unsupervised (`flowmatch match`) vs supervised (`flowmatch match --model`: C the
fit of Eq. (2) with the learned D, Y_p the learned subspace). Writes OUT (markdown) and OUT_DIR/*.json.

    scripts/learn_study.py --bin target/release/flowmatch --data ../shared/data \
        --out docs/results/learn.md --out-dir docs/results/learn [--flow-pairs 2]

Sets (training / validation shapes), fixed or drawn with the stated seed:
  faust:   FAUST-5k tr_reg_080..084 / tr_reg_085..089 (one subject, 10 poses)
  centaur: TOSCA-5k centaur0..3 / centaur4, centaur5
  scape:   SCAPE, 12 meshes drawn by random.Random(14).sample: 8 training, 4 validation
"""
import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def sets(data):
    scape = sorted(f[:-4] for f in os.listdir(os.path.join(data, 'scape', 'Meshes')) if f.endswith('.off'))
    s = random.Random(14).sample(scape, 12)
    return [
        ('faust', 'faust-5k', [f'tr_reg_{i:03d}' for i in range(80, 85)], [f'tr_reg_{i:03d}' for i in range(85, 90)]),
        ('centaur', 'tosca-5k', [f'centaur{i}' for i in range(4)], ['centaur4', 'centaur5']),
        ('scape', 'scape', s[:8], s[8:]),
    ]


def mesh_path(data, ds, name):
    sub = 'Meshes' if ds == 'scape' else 'vtx_5k'
    return os.path.join(data, ds, sub, name + '.off')


def gt_arg(data, ds, s, t):
    if ds == 'scape':
        return 'identity'
    c = os.path.join(data, ds, 'vtx_5k', 'corres')
    return f'{c}/{s}.vts:{c}/{t}.vts'


def run(cmd):
    print('+', ' '.join(cmd), file=sys.stderr)
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def mean_geo(result, which):
    m = result['metrics'].get(which) or {}
    if which == 'flow':
        m = m.get('map', m)
    g = m.get('geodesic_error') or {}
    return g.get('mean')


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--bin', required=True)
    ap.add_argument('--data', required=True)
    ap.add_argument('--out', required=True)
    ap.add_argument('--out-dir', required=True)
    ap.add_argument('--flow-pairs', type=int, default=2)
    ap.add_argument('--only', nargs='*')
    a = ap.parse_args()
    os.makedirs(a.out_dir, exist_ok=True)
    lines = ['# Supervised functional maps (issue 14)', '',
             f'Written by `scripts/learn_study.py --flow-pairs {a.flow_pairs}'
             + (f' --only {" ".join(a.only)}' if a.only else '') + '` (module doc: sets and seed), '
             + f'binary `{os.path.relpath(a.bin, REPO)}` (relative to the repository), started {time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())} at load '
             + '%.2f / %.2f / %.2f (1/5/15 min; times mean something only below 1.5).' % os.getloadavg(),
             '`||C - C*||_F`: C the k x k fit of Eq. (1) at uniform weights (plain) or the learned D;',
             'C* = C_T of the ground-truth map; k = 150, p = 70. Flow: mean geodesic error (sqrt(area)',
             'units) of the final map of `flowmatch match` (unsupervised: its default candidates and',
             'ZoomOut) vs `match --model` (supervised: C(D) used as it is, Y_p in Eq. 8).', '']
    with tempfile.TemporaryDirectory() as tmp:
        for name, ds, train, val in sets(a.data):
            if a.only and name not in a.only:
                continue
            tr, va = os.path.join(tmp, name + '_train.txt'), os.path.join(tmp, name + '_val.txt')
            open(tr, 'w').write('\n'.join(train) + '\n')
            open(va, 'w').write('\n'.join(val) + '\n')
            model = os.path.join(tmp, name + '.model')
            rep = json.loads(run([a.bin, 'learn', os.path.join(a.data, ds), '--train', tr,
                                  '--validate', va, '--k', '150', '--p', '70', '--out', model]))
            e = rep['errors']
            lines += [f'## {name} ({ds})', '',
                      f'Training: {", ".join(train)} ({e["training_pairs"]} ordered pairs); validation: '
                      f'{", ".join(val)} ({e["validation_pairs"]} pairs). Learning: {rep["iterations"]} '
                      f'iterations ({rep["stop"]}), {rep["seconds"]["learn"]:.1f} s of {rep["seconds"]["total"]:.1f} s total.', '',
                      f'Mean `||C - C*||_F`: training {e["training_uniform"]:.3f} → {e["training"]:.3f}, '
                      f'validation {e["validation_uniform"]:.3f} → {e["validation"]:.3f} '
                      f'({100 * (1 - e["validation"] / e["validation_uniform"]):.1f}% lower).', '',
                      '| validation pair | plain Eq. (1) | learned D | change | flow unsupervised | flow supervised |',
                      '|---|---|---|---|---|---|']
            for i, p in enumerate(rep['validation']):
                fu = fs = ''
                if i < a.flow_pairs:
                    s, t = p['pair'].split(' -> ')
                    S, T = mesh_path(a.data, ds, s), mesh_path(a.data, ds, t)
                    gt = gt_arg(a.data, ds, s, t)
                    ru = os.path.join(a.out_dir, f'{name}_{s}_{t}_unsupervised.json')
                    rs = os.path.join(a.out_dir, f'{name}_{s}_{t}_supervised.json')
                    run([a.bin, 'match', S, T, '--ground-truth', gt, '--out', ru])
                    run([a.bin, 'match', S, T, '--ground-truth', gt, '--model', model, '--out', rs])
                    gu = mean_geo(json.load(open(ru)), 'refine') or mean_geo(json.load(open(ru)), 'flow')
                    gs = mean_geo(json.load(open(rs)), 'refine') or mean_geo(json.load(open(rs)), 'flow')
                    fu, fs = f'{gu:.4f}', f'{gs:.4f}'
                    for f in (ru, rs):  # keep the summaries, not the maps
                        r = json.load(open(f))
                        json.dump({k: r[k] for k in ('metrics', 'objective', 'functional_map', 'warnings') if k in r},
                                  open(f, 'w'))
                lines.append(f'| {p["pair"]} | {p["uniform"]:.3f} | {p["learned"]:.3f} | '
                             f'{100 * (p["learned"] / p["uniform"] - 1):+.1f}% | {fu} | {fs} |')
            lines.append('')
            rep['model'] = os.path.basename(rep['model'])  # a temporary file
            json.dump(rep, open(os.path.join(a.out_dir, name + '_learn.json'), 'w'), indent=1)
    lines.append('Finished %s at load %.2f / %.2f / %.2f.' % ((time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime()),) + os.getloadavg()))
    open(a.out, 'w').write('\n'.join(lines) + '\n')


if __name__ == '__main__':
    main()
