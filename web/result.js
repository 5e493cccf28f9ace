// Reader of the binary result (`GET /v1/jobs/{id}/result?format=bin`; layout in
// src/service/result_bin.rs and openapi.yaml): "FMRB", u32 version, u32 header length H,
// H bytes of JSON, then little-endian typed arrays at the header's offsets.

export class ResultFormatError extends Error {}

/// Parse an ArrayBuffer: { version, arrays: { name: Float32Array | Uint32Array }, shapes,
/// result } (`result`: the JSON result without its arrays).
export function parseResult(buffer) {
  if (buffer.byteLength < 12) throw new ResultFormatError(`${buffer.byteLength} bytes: too short`);
  const dv = new DataView(buffer);
  const magic = String.fromCharCode(...new Uint8Array(buffer, 0, 4));
  if (magic !== 'FMRB') throw new ResultFormatError(`magic ${JSON.stringify(magic)}, expected "FMRB"`);
  const version = dv.getUint32(4, true);
  if (version !== 1) throw new ResultFormatError(`version ${version}, this viewer reads 1`);
  const h = dv.getUint32(8, true);
  if (12 + h > buffer.byteLength) throw new ResultFormatError(`header of ${h} bytes past the end`);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 12, h)));
  const base = 12 + h;
  const arrays = {};
  const shapes = {};
  for (const [name, a] of Object.entries(header.arrays)) {
    const len = a.shape.reduce((x, y) => x * y, 1);
    const start = base + a.offset;
    if (start + 4 * len > buffer.byteLength) {
      throw new ResultFormatError(`array ${name} runs past the end`);
    }
    // Copies: the header length keeps offsets 4-aligned, but a copy also frees the buffer.
    const bytes = buffer.slice(start, start + 4 * len);
    if (a.dtype === 'f32') arrays[name] = littleEndian() ? new Float32Array(bytes) : swap(bytes, 'f');
    else if (a.dtype === 'u32') arrays[name] = littleEndian() ? new Uint32Array(bytes) : swap(bytes, 'u');
    else throw new ResultFormatError(`array ${name}: dtype ${a.dtype}`);
    shapes[name] = a.shape;
  }
  for (const need of ['source_vertices', 'source_faces', 'target_vertices', 'target_faces',
    'final_face', 'final_bary', 'flow_face', 'flow_bary', 'initial_face', 'initial_bary',
    'nn_vertex']) {
    if (!(need in arrays)) throw new ResultFormatError(`array ${need} missing`);
  }
  return { version, arrays, shapes, result: header.result };
}

function littleEndian() {
  return new Uint8Array(new Uint32Array([1]).buffer)[0] === 1;
}

function swap(bytes, kind) {
  const dv = new DataView(bytes);
  const n = bytes.byteLength / 4;
  const out = kind === 'f' ? new Float32Array(n) : new Uint32Array(n);
  for (let i = 0; i < n; i++) out[i] = kind === 'f' ? dv.getFloat32(4 * i, true) : dv.getUint32(4 * i, true);
  return out;
}

/// Build a binary result (the inverse of parseResult), for tests.
export function buildResult(arrays, result) {
  const entries = [];
  let offset = 0;
  const meta = {};
  for (const [name, { dtype, shape, data }] of Object.entries(arrays)) {
    meta[name] = { dtype, shape, offset };
    entries.push(dtype === 'f32' ? new Float32Array(data) : new Uint32Array(data));
    offset += 4 * data.length;
  }
  let json = JSON.stringify({ version: 1, arrays: meta, result });
  while (new TextEncoder().encode(json).length % 4) json += ' ';
  const hb = new TextEncoder().encode(json);
  const out = new Uint8Array(12 + hb.length + offset);
  out.set([70, 77, 82, 66]);
  const dv = new DataView(out.buffer);
  dv.setUint32(4, 1, true);
  dv.setUint32(8, hb.length, true);
  out.set(hb, 12);
  let o = 12 + hb.length;
  for (const e of entries) {
    out.set(new Uint8Array(e.buffer), o);
    o += e.byteLength;
  }
  return out.buffer;
}
