// Unit tests of the viewer's arithmetic (node --test web/test). Each checks a fact computed
// independently of the function under test.
import test from 'node:test';
import assert from 'node:assert/strict';
import * as M from '../math.js';
import { parseResult, buildResult } from '../result.js';
import { parseMapFile, parseIndexList, jobOptions, InputError } from '../inputs.js';

// A unit square split in two triangles in the plane z = 0, and a tetrahedron.
const square = { pos: new Float32Array([0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0]), faces: new Uint32Array([0, 1, 2, 0, 2, 3]) };

test('interpolate is the barycentric combination of the face corners', () => {
  const face = new Uint32Array([0, 1, 1]);
  const bary = new Float32Array([1, 0, 0, 0.2, 0.3, 0.5, 1 / 3, 1 / 3, 1 / 3]);
  const p = M.interpolate(square.pos, square.faces, face, bary);
  assert.deepEqual(Array.from(p.slice(0, 3)), [0, 0, 0]);
  // Face 1 = (0, 2, 3): 0.2 (0,0) + 0.3 (1,1) + 0.5 (0,1) = (0.3, 0.8).
  assert.ok(Math.abs(p[3] - 0.3) < 1e-6 && Math.abs(p[4] - 0.8) < 1e-6 && p[5] === 0);
  assert.ok(Math.abs(p[6] - 1 / 3) < 1e-6 && Math.abs(p[7] - 2 / 3) < 1e-6);
});

test('colour transfer of an affine map reproduces the colour field at the images', () => {
  // Images of 50 random points under x -> 2x + 1 read the colour field of the target's box.
  const n = 50;
  const src = new Float32Array(3 * n).map((_, i) => ((i * 7919) % 101) / 101);
  const img = src.map((x) => 2 * x + 1);
  const box = M.bbox(img);
  const c = M.transferColours(img, (p) => M.colourField(p, box));
  for (let i = 0; i < n; i++) {
    for (let k = 0; k < 3; k++) {
      const expect = (img[3 * i + k] - box.min[k]) / (box.max[k] - box.min[k]);
      assert.ok(Math.abs(c[3 * i + k] - expect) < 1e-6);
    }
  }
});

test('checkerboard alternates between neighbouring cells, also below zero', () => {
  assert.equal(M.checker([0.5, 0.5, 0.5], 1), 0);
  assert.equal(M.checker([1.5, 0.5, 0.5], 1), 1);
  assert.equal(M.checker([-0.5, 0.5, 0.5], 1), 1);
  assert.equal(M.checker([-0.5, -0.5, 0.5], 1), 0);
});

test('a mirrored map flips every face, the identity none; stretch is the edge ratio', () => {
  const fn = M.faceNormals(square.pos, square.faces);
  assert.ok(Math.abs(fn.area - 1) < 1e-6);
  const normalsAt = M.imageNormalsOfFaces(fn.normals, new Uint32Array([0, 0, 0, 0]));
  const id = M.faceQuality(square.pos, square.faces, square.pos, normalsAt, 1, 1);
  assert.deepEqual(Array.from(id.flipped), [0, 0]);
  assert.ok(Math.abs(id.stretch[0] - 1) < 1e-6);
  // x -> 1 - x mirrors the square onto itself: orientation reversed against the normal +z.
  const mirror = square.pos.map((x, i) => (i % 3 === 0 ? 1 - x : x));
  const m = M.faceQuality(square.pos, square.faces, mirror, normalsAt, 1, 1);
  assert.deepEqual(Array.from(m.flipped), [1, 1]);
  // Scaling the images by 6 (same target area) stretches every edge by 6.
  const big = square.pos.map((x) => 6 * x);
  const s = M.faceQuality(square.pos, square.faces, big, normalsAt, 1, 1);
  assert.ok(Math.abs(s.stretch[1] - 6) < 1e-5);
  // Normalised by sqrt(area): a target of area 36 makes the same images unstretched.
  assert.ok(Math.abs(M.faceQuality(square.pos, square.faces, big, normalsAt, 1, 36).stretch[0] - 1) < 1e-5);
});

test('spreadValues keeps known values and weights the others by inverse squared distance', () => {
  const pos = new Float32Array([0, 0, 0, 1, 0, 0, 3, 0, 0]);
  const out = M.spreadValues(pos, new Uint32Array([0, 2]), new Float32Array([1, 5]), 2);
  assert.equal(out[0], 1);
  assert.equal(out[2], 5);
  // Vertex 1: distances 1 and 2, weights 1 and 1/4.
  assert.ok(Math.abs(out[1] - (1 * 1 + 5 * 0.25) / 1.25) < 1e-6);
  // Repeated entries average.
  const rep = M.spreadValues(pos, new Uint32Array([0, 0]), new Float32Array([1, 3]), 1);
  assert.equal(rep[0], 2);
  assert.equal(rep[2], 2);
});

test('raycast hits the nearest triangle with the barycentric weights of the hit point', () => {
  const hit = M.raycast(square.pos, square.faces, [0.7, 0.2, 5], [0, 0, -1]);
  assert.equal(hit.face, 0);
  const p = M.interpolate(square.pos, square.faces, new Uint32Array([hit.face]), new Float32Array(hit.bary));
  assert.ok(Math.abs(p[0] - 0.7) < 1e-6 && Math.abs(p[1] - 0.2) < 1e-6);
  assert.ok(Math.abs(hit.t - 5) < 1e-9);
  assert.equal(M.raycast(square.pos, square.faces, [2, 2, 5], [0, 0, -1]), null);
});

test('cumulative curve counts errors at or below each threshold', () => {
  const c = M.cumulative([0.3, 0.1, 0.2, 0.1], [0, 0.1, 0.25, 1]);
  assert.deepEqual(c, [[0, 0], [0.1, 0.5], [0.25, 0.75], [1, 1]]);
});

test('heat colours run from blue to red and clamp', () => {
  assert.deepEqual(M.heat(0), [0.1, 0.2, 0.9]);
  assert.deepEqual(M.heat(1), [0.9, 0.1, 0.1]);
  assert.deepEqual(M.heat(7), M.heat(1));
  assert.deepEqual(M.heat(NaN), M.heat(1));
});

test('lookAt maps the eye to the origin and the centre onto -z', () => {
  const v = M.lookAt([1, 2, 3], [1, 2, 0], [0, 1, 0]);
  const apply = (p) => [0, 1, 2].map((r) => v[r] * p[0] + v[4 + r] * p[1] + v[8 + r] * p[2] + v[12 + r]);
  assert.deepEqual(apply([1, 2, 3]).map((x) => Math.abs(x) < 1e-6 ? 0 : x), [0, 0, 0]);
  const c = apply([1, 2, 0]);
  assert.ok(Math.abs(c[0]) < 1e-6 && Math.abs(c[1]) < 1e-6 && Math.abs(c[2] + 3) < 1e-6);
});

test('binary result round trip', () => {
  const buf = buildResult({
    source_vertices: { dtype: 'f32', shape: [4, 3], data: Array.from(square.pos) },
    source_faces: { dtype: 'u32', shape: [2, 3], data: Array.from(square.faces) },
    target_vertices: { dtype: 'f32', shape: [4, 3], data: Array.from(square.pos) },
    target_faces: { dtype: 'u32', shape: [2, 3], data: Array.from(square.faces) },
    final_face: { dtype: 'u32', shape: [4], data: [0, 0, 1, 1] },
    final_bary: { dtype: 'f32', shape: [4, 3], data: new Array(12).fill(1 / 3) },
    flow_face: { dtype: 'u32', shape: [4], data: [0, 0, 1, 1] },
    flow_bary: { dtype: 'f32', shape: [4, 3], data: new Array(12).fill(1 / 3) },
    initial_face: { dtype: 'u32', shape: [4], data: [1, 1, 1, 1] },
    initial_bary: { dtype: 'f32', shape: [4, 3], data: new Array(12).fill(0.5) },
    nn_vertex: { dtype: 'u32', shape: [4], data: [3, 2, 1, 0] },
  }, { warnings: ['x'] });
  const r = parseResult(buf);
  assert.deepEqual(Array.from(r.arrays.nn_vertex), [3, 2, 1, 0]);
  assert.deepEqual(Array.from(r.arrays.initial_face), [1, 1, 1, 1]);
  assert.equal(r.arrays.source_vertices[3], 1);
  assert.deepEqual(r.result.warnings, ['x']);
  assert.throws(() => parseResult(new ArrayBuffer(8)), /too short/);
  const bad = new Uint8Array(buf.slice(0));
  bad[0] = 88;
  assert.throws(() => parseResult(bad.buffer), /magic/);
});

test('map files: JSON passes, vertex lists are 0-based, .vts 1-based; bad tokens are named', () => {
  assert.deepEqual(parseMapFile('t0.json', '{"vertex": [2, 0]}', 'initial_map'), { vertex: [2, 0] });
  assert.deepEqual(parseMapFile('t0.txt', '2\n0 1\n', 'initial_map'), { vertex: [2, 0, 1] });
  assert.deepEqual(parseMapFile('gt.vts', '3 1 2', 'ground_truth'), { vertex: [2, 0, 1] });
  assert.throws(() => parseMapFile('t0.txt', '1 x 2', 'initial_map'), /entry 1: "x"/);
  assert.throws(() => parseIndexList('0', true), InputError);
  assert.throws(() => parseMapFile('t0.json', '{"source": [1]}', 'initial_map'), /expected an object/);
  assert.deepEqual(jobOptions({ k: '30', fields: '', maxIters: '5', zoomout: true, refine: false, metrics: true }),
    { k: 30, max_iters: 5, refine: { enabled: false } });
  assert.throws(() => jobOptions({ k: '2.5' }), /k = "2.5"/);
});

test('the up permutation brings the chosen axis to y; its matrix and inverse agree', async () => {
  const { upPermutation } = await import('../gl.js');
  for (const up of [0, 1, 2]) {
    const P = upPermutation(up);
    const e = [0, 0, 0];
    e[up] = 1;
    assert.deepEqual(P.p(e), [0, 1, 0]);
    const v = [1, 2, 3];
    assert.deepEqual(P.inv(P.p(v)), v);
    const mv = [0, 1, 2].map((r) => P.m[r] * v[0] + P.m[4 + r] * v[1] + P.m[8 + r] * v[2]);
    assert.deepEqual(mv, P.p(v));
  }
});
