#!/usr/bin/env python3
"""Fig. 4 of the paper over the whole-pipeline results that scripts/match_scape_eval.py wrote:
mean cumulative error curves (at 0.05 / 0.1 / 0.25) of BIM (T0), the flow and the NN conversion,
from the `metrics` object of each result, and the pairs where the flow is worse than BIM.

USAGE  python3 scripts/fig4_summary.py WORKDIR [WORKDIR ...]
"""
import sys
import json,glob,os
files=[]
for d in sys.argv[1:]:
    files+= [f for f in sorted(glob.glob(d+'/mesh*_mesh*.json')) if not f.endswith('.eval.json')]
def at(curve,t):
    best=min(curve,key=lambda p:abs(p[0]-t)); return best[1]
rows=[]
for f in files:
    m=json.load(open(f))['metrics']
    rows.append({k:(m[k]['geodesic_error']['mean'], [at(m[k]['geodesic_error']['curve'],t) for t in (0.05,0.1,0.25)], m[k]['edge_stretch']['frac_above_5']) for k in ('flow','initial','nn')})
n=len(rows)
print('pairs',n)
for k in ('initial','flow','nn'):
    c=[100*sum(r[k][1][j] for r in rows)/n for j in range(3)]
    print(k, 'mean err %.4f'%(sum(r[k][0] for r in rows)/n), 'pct<=0.05/0.1/0.25 %.1f / %.1f / %.1f'%tuple(c), 'stretch>5 %.4f'%(sum(r[k][2] for r in rows)/n))
good=[r for r in rows if r['initial'][0]<0.2]
print('pairs with BIM mean < 0.2:',len(good))
for k in ('initial','flow'):
    c=[100*sum(r[k][1][j] for r in good)/len(good) for j in range(3)]
    print('  ',k,'mean err %.4f'%(sum(r[k][0] for r in good)/len(good)),'pct %.1f / %.1f / %.1f'%tuple(c))
print('flow <= BIM on', sum(1 for r in rows if r['flow'][0]<=r['initial'][0]), 'of', n)
print('flow worse pairs:', [(os.path.basename(f)[:-5], round(r['flow'][0],4), round(r['initial'][0],4)) for f,r in zip(files,rows) if r['flow'][0]>r['initial'][0]])
