// Arithmetic of the viewer, free of the DOM and WebGL (unit-tested by `node --test web/test`).
// Conventions (docs/design.md §1): a map goes from the source N to the target M, one target
// surface point (face, barycentric weights) per source vertex; arrays are flat typed arrays,
// positions [x0, y0, z0, x1, ...], faces [a0, b0, c0, ...], 0-based.

/// The point sum_i bary[i] * P[face[i]] of each surface point: Float32Array (n x 3).
export function interpolate(positions, faces, face, bary) {
  const n = face.length;
  const out = new Float32Array(3 * n);
  for (let i = 0; i < n; i++) {
    const f = face[i];
    for (let c = 0; c < 3; c++) {
      const w = bary[3 * i + c];
      const v = faces[3 * f + c];
      out[3 * i] += w * positions[3 * v];
      out[3 * i + 1] += w * positions[3 * v + 1];
      out[3 * i + 2] += w * positions[3 * v + 2];
    }
  }
  return out;
}

/// Positions of the target vertices `vertex[i]`: the images of a vertex map (n x 3).
export function gather(positions, vertex) {
  const out = new Float32Array(3 * vertex.length);
  for (let i = 0; i < vertex.length; i++) {
    const v = vertex[i];
    out[3 * i] = positions[3 * v];
    out[3 * i + 1] = positions[3 * v + 1];
    out[3 * i + 2] = positions[3 * v + 2];
  }
  return out;
}

function sub(a, i, b, j) {
  return [a[3 * i] - b[3 * j], a[3 * i + 1] - b[3 * j + 1], a[3 * i + 2] - b[3 * j + 2]];
}
function cross(u, v) {
  return [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
}
function dot(u, v) {
  return u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
}
function norm(u) {
  return Math.sqrt(dot(u, u));
}

/// Unit face normals (f x 3) and the total area.
export function faceNormals(positions, faces) {
  const f = faces.length / 3;
  const out = new Float32Array(3 * f);
  let area = 0;
  for (let t = 0; t < f; t++) {
    const [a, b, c] = [faces[3 * t], faces[3 * t + 1], faces[3 * t + 2]];
    const n = cross(sub(positions, b, positions, a), sub(positions, c, positions, a));
    const l = norm(n);
    area += 0.5 * l;
    if (l > 0) for (let k = 0; k < 3; k++) out[3 * t + k] = n[k] / l;
  }
  return { normals: out, area };
}

/// Area-weighted unit vertex normals (n x 3).
export function vertexNormals(positions, faces) {
  const out = new Float32Array(positions.length);
  for (let t = 0; t < faces.length / 3; t++) {
    const [a, b, c] = [faces[3 * t], faces[3 * t + 1], faces[3 * t + 2]];
    const n = cross(sub(positions, b, positions, a), sub(positions, c, positions, a));
    for (const v of [a, b, c]) for (let k = 0; k < 3; k++) out[3 * v + k] += n[k];
  }
  for (let v = 0; v < out.length / 3; v++) {
    const l = Math.hypot(out[3 * v], out[3 * v + 1], out[3 * v + 2]);
    if (l > 0) for (let k = 0; k < 3; k++) out[3 * v + k] /= l;
  }
  return out;
}

/// Flipped and stretched source faces under a map, as the crate's metrics define them
/// (src/metrics/quality.rs): the image triangle of source face t is (P0, P1, P2), the images
/// of its corners; it is flipped when <(P1 - P0) x (P2 - P0), n_ref> < 0, n_ref the sum of the
/// target normals at the three images (`imageNormals`, n x 3). Its stretch is the largest
/// ratio over its edges of (|T a - T b| / sqrt(area M)) / (|a - b| / sqrt(area N)).
/// Returns { flipped: Uint8Array(f), stretch: Float32Array(f) }.
export function faceQuality(srcPos, srcFaces, images, imageNormals, areaN, areaM) {
  const f = srcFaces.length / 3;
  const flipped = new Uint8Array(f);
  const stretch = new Float32Array(f);
  const sn = Math.sqrt(areaN);
  const sm = Math.sqrt(areaM);
  for (let t = 0; t < f; t++) {
    const v = [srcFaces[3 * t], srcFaces[3 * t + 1], srcFaces[3 * t + 2]];
    const c = cross(sub(images, v[1], images, v[0]), sub(images, v[2], images, v[0]));
    const nref = [0, 0, 0];
    for (const x of v) for (let k = 0; k < 3; k++) nref[k] += imageNormals[3 * x + k];
    flipped[t] = norm(c) > 0 && dot(c, nref) < 0 ? 1 : 0;
    let s = 0;
    for (let e = 0; e < 3; e++) {
      const [a, b] = [v[e], v[(e + 1) % 3]];
      const ls = norm(sub(srcPos, a, srcPos, b)) / sn;
      const lm = norm(sub(images, a, images, b)) / sm;
      if (ls > 0) s = Math.max(s, lm / ls);
    }
    stretch[t] = s;
  }
  return { flipped, stretch };
}

/// The target normal at each image point: the unit normal of its face (n x 3).
export function imageNormalsOfFaces(targetFaceNormals, face) {
  return gather(targetFaceNormals, face);
}

/// Axis-aligned bounding box { min: [3], max: [3], diag } of a position array.
export function bbox(positions) {
  const min = [Infinity, Infinity, Infinity];
  const max = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < positions.length; i += 3) {
    for (let k = 0; k < 3; k++) {
      min[k] = Math.min(min[k], positions[i + k]);
      max[k] = Math.max(max[k], positions[i + k]);
    }
  }
  const diag = Math.hypot(max[0] - min[0], max[1] - min[1], max[2] - min[2]);
  return { min, max, diag };
}

/// The 3-D checkerboard on the target: 1 or 0 for the cell of p (cells of side `size`).
/// Shaders compute the same per fragment; this is the reference the tests check.
export function checker(p, size) {
  const s = Math.floor(p[0] / size) + Math.floor(p[1] / size) + Math.floor(p[2] / size);
  return ((s % 2) + 2) % 2;
}

/// The colour field on the target: p mapped linearly from the bounding box to RGB in [0, 1].
export function colourField(p, box) {
  return [0, 1, 2].map((k) => {
    const w = box.max[k] - box.min[k];
    return w > 0 ? Math.min(1, Math.max(0, (p[k] - box.min[k]) / w)) : 0.5;
  });
}

/// Colour transfer: the colour of source vertex i is `colour(T(i))`, the target's colour
/// function read at the image point (n x 3 RGB in [0, 1]).
export function transferColours(images, colour) {
  const n = images.length / 3;
  const out = new Float32Array(3 * n);
  for (let i = 0; i < n; i++) {
    const c = colour([images[3 * i], images[3 * i + 1], images[3 * i + 2]]);
    out.set(c, 3 * i);
  }
  return out;
}

/// Heat-map colour of t in [0, 1] (blue, cyan, green, yellow, red), clamped.
export function heat(t) {
  const x = Math.min(1, Math.max(0, Number.isFinite(t) ? t : 1)) * 4;
  const stops = [
    [0.1, 0.2, 0.9],
    [0.0, 0.8, 0.9],
    [0.1, 0.8, 0.2],
    [0.95, 0.85, 0.1],
    [0.9, 0.1, 0.1],
  ];
  const i = Math.min(3, Math.floor(x));
  const u = x - i;
  return [0, 1, 2].map((k) => stops[i][k] * (1 - u) + stops[i + 1][k] * u);
}

/// Per-vertex values from values known at some vertices: vertex v gets the inverse-distance
/// weighted mean (weights 1/d^2, Euclidean on the source) of the `k` nearest known vertices;
/// a known vertex keeps its own value (the mean of its entries if it repeats).
/// `known` (P) are vertex ids, `values` (P) their values. Returns Float32Array(n).
export function spreadValues(positions, known, values, k = 4) {
  const n = positions.length / 3;
  const sum = new Float64Array(n);
  const cnt = new Uint32Array(n);
  for (let j = 0; j < known.length; j++) {
    sum[known[j]] += values[j];
    cnt[known[j]] += 1;
  }
  const ids = [];
  for (let v = 0; v < n; v++) if (cnt[v] > 0) ids.push(v);
  const out = new Float32Array(n);
  if (ids.length === 0) return out.fill(NaN);
  const val = ids.map((v) => sum[v] / cnt[v]);
  const kk = Math.min(k, ids.length);
  const bestD = new Float64Array(kk);
  const bestJ = new Int32Array(kk);
  for (let v = 0; v < n; v++) {
    if (cnt[v] > 0) {
      out[v] = sum[v] / cnt[v];
      continue;
    }
    bestD.fill(Infinity);
    for (let j = 0; j < ids.length; j++) {
      const u = ids[j];
      const dx = positions[3 * v] - positions[3 * u];
      const dy = positions[3 * v + 1] - positions[3 * u + 1];
      const dz = positions[3 * v + 2] - positions[3 * u + 2];
      const d = dx * dx + dy * dy + dz * dz;
      if (d < bestD[kk - 1]) {
        let m = kk - 1;
        while (m > 0 && bestD[m - 1] > d) {
          bestD[m] = bestD[m - 1];
          bestJ[m] = bestJ[m - 1];
          m--;
        }
        bestD[m] = d;
        bestJ[m] = j;
      }
    }
    let ws = 0;
    let s = 0;
    for (let m = 0; m < kk; m++) {
      const w = 1 / Math.max(bestD[m], 1e-30);
      ws += w;
      s += w * val[bestJ[m]];
    }
    out[v] = s / ws;
  }
  return out;
}

/// Closest hit of the ray o + t d (t > 0) with the triangles (Moller-Trumbore), or null:
/// { face, t, bary: [w0, w1, w2] } with the hit point sum w_k P[faces[3 face + k]].
export function raycast(positions, faces, o, d) {
  let best = null;
  for (let f = 0; f < faces.length / 3; f++) {
    const a = faces[3 * f];
    const b = faces[3 * f + 1];
    const c = faces[3 * f + 2];
    const e1 = sub(positions, b, positions, a);
    const e2 = sub(positions, c, positions, a);
    const p = cross(d, e2);
    const det = dot(e1, p);
    if (Math.abs(det) < 1e-20) continue;
    const inv = 1 / det;
    const s = [o[0] - positions[3 * a], o[1] - positions[3 * a + 1], o[2] - positions[3 * a + 2]];
    const u = dot(s, p) * inv;
    if (u < 0 || u > 1) continue;
    const q = cross(s, e1);
    const v = dot(d, q) * inv;
    if (v < 0 || u + v > 1) continue;
    const t = dot(e2, q) * inv;
    if (t > 0 && (best === null || t < best.t)) best = { face: f, t, bary: [1 - u - v, u, v] };
  }
  return best;
}

/// Fraction-of-points curve of errors (sorted copy): [t, #{e <= t} / P] at the thresholds.
export function cumulative(errors, thresholds) {
  const s = Float64Array.from(errors).sort();
  let j = 0;
  return thresholds.map((t) => {
    while (j < s.length && s[j] <= t) j++;
    return [t, s.length ? j / s.length : 0];
  });
}

// ---------- 4 x 4 matrices (column-major, as WebGL takes them) ----------

export function perspective(fovy, aspect, near, far) {
  const f = 1 / Math.tan(fovy / 2);
  const nf = 1 / (near - far);
  return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0,
    2 * far * near * nf, 0]);
}

export function lookAt(eye, centre, up) {
  const z = normalise([eye[0] - centre[0], eye[1] - centre[1], eye[2] - centre[2]]);
  const x = normalise(cross(up, z));
  const y = cross(z, x);
  return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
    -dot(x, eye), -dot(y, eye), -dot(z, eye), 1]);
}

export function multiply(a, b) {
  const out = new Float32Array(16);
  for (let c = 0; c < 4; c++) {
    for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[4 * k + r] * b[4 * c + k];
      out[4 * c + r] = s;
    }
  }
  return out;
}

export function normalise(u) {
  const l = norm(u);
  return l > 0 ? [u[0] / l, u[1] / l, u[2] / l] : [0, 0, 0];
}

/// Orbit camera: eye position around `centre` at `distance`, yaw about +y, pitch up.
export function orbitEye(centre, distance, yaw, pitch) {
  return [
    centre[0] + distance * Math.cos(pitch) * Math.sin(yaw),
    centre[1] + distance * Math.sin(pitch),
    centre[2] + distance * Math.cos(pitch) * Math.cos(yaw),
  ];
}
