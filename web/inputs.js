// Reading the optional map files of a job (initial map, ground truth) into the JSON bodies of
// `POST /v1/jobs` (openapi.yaml: VertexMap, PointsMap, Pairs). Pure: unit-tested by node.

export class InputError extends Error {}

/// Whitespace-separated non-negative integers; `oneBased` subtracts 1 (the `.vts` files).
/// Names the first bad token by its position.
export function parseIndexList(text, oneBased) {
  const tokens = text.split(/\s+/).filter((t) => t.length);
  return tokens.map((t, i) => {
    if (!/^\d+$/.test(t)) throw new InputError(`entry ${i}: ${JSON.stringify(t)} is not a vertex index`);
    const v = Number(t) - (oneBased ? 1 : 0);
    if (v < 0) throw new InputError(`entry ${i}: index 0 in a 1-based .vts file`);
    return v;
  });
}

/// An initial map or ground-truth file: JSON (passed through after a shape check) or a list of
/// target vertex ids, one per source vertex (`.vts`: 1-based; otherwise 0-based).
export function parseMapFile(name, text, what) {
  const trimmed = text.trim();
  if (trimmed.startsWith('{')) {
    let v;
    try {
      v = JSON.parse(trimmed);
    } catch (e) {
      throw new InputError(`${name}: ${e.message}`);
    }
    const ok = Array.isArray(v.vertex) || (Array.isArray(v.face) && Array.isArray(v.bary)) ||
      (what === 'ground_truth' && Array.isArray(v.source) && Array.isArray(v.target));
    if (!ok) throw new InputError(`${name}: expected an object with "vertex" or "face" and "bary"${what === 'ground_truth' ? ' or "source" and "target"' : ''}`);
    if (v.face && v.bary) return { face: v.face, bary: v.bary };
    if (v.vertex) return { vertex: v.vertex };
    return v;
  }
  try {
    return { vertex: parseIndexList(trimmed, name.toLowerCase().endsWith('.vts')) };
  } catch (e) {
    throw new InputError(`${name}: ${e.message}`);
  }
}

/// The `options` of the job body from the form's raw values (empty strings are left out, so
/// the server's defaults apply).
export function jobOptions({ k, fields, maxIters, zoomout, refine, metrics }) {
  const o = {};
  const int = (s, name) => {
    if (s === '' || s === undefined) return undefined;
    const v = Number(s);
    if (!Number.isInteger(v) || v < 0) throw new InputError(`${name} = ${JSON.stringify(s)} is not a non-negative integer`);
    return v;
  };
  if (int(k, 'k') !== undefined) o.k = int(k, 'k');
  if (int(fields, 'fields') !== undefined) o.fields = int(fields, 'fields');
  if (int(maxIters, 'max_iters') !== undefined) o.max_iters = int(maxIters, 'max_iters');
  if (zoomout === false) o.zoomout = false;
  if (refine === false) o.refine = { enabled: false };
  if (metrics === false) o.metrics = false;
  return o;
}
