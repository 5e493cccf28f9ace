#!/usr/bin/env python3
"""Write a small generated mesh as OFF to stdout: an icosphere (subdivided icosahedron projected
to the unit sphere), optionally scaled per axis so that two outputs share their connectivity
(vertex i of one corresponds to vertex i of the other).

    scripts/icosphere.py LEVEL [SX SY SZ]   # level 1: 42 vertices, 2: 162, 3: 642

Used by scripts/contract.sh and scripts/load.sh (no real data in the repo or its scripts).
"""
import math
import sys


def icosphere(level):
    t = (1.0 + math.sqrt(5.0)) / 2.0
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0),
             (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
             (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11),
             (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
             (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
             (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [normalise(v) for v in verts]
    for _ in range(level):
        mid = {}

        def midpoint(a, b):
            key = (min(a, b), max(a, b))
            if key not in mid:
                va, vb = verts[a], verts[b]
                verts.append(normalise(tuple((x + y) / 2 for x, y in zip(va, vb))))
                mid[key] = len(verts) - 1
            return mid[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = midpoint(a, b), midpoint(b, c), midpoint(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    return verts, faces


def normalise(v):
    n = math.sqrt(sum(x * x for x in v))
    return tuple(x / n for x in v)


def main():
    if len(sys.argv) not in (2, 5):
        sys.exit(__doc__)
    level = int(sys.argv[1])
    scale = [float(s) for s in sys.argv[2:5]] or [1.0, 1.0, 1.0]
    verts, faces = icosphere(level)
    out = ["OFF", f"{len(verts)} {len(faces)} 0"]
    out += [" ".join(f"{x * s:.9g}" for x, s in zip(v, scale)) for v in verts]
    out += [f"3 {a} {b} {c}" for a, b, c in faces]
    sys.stdout.write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
