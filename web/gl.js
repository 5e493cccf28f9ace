// WebGL2 rendering of one mesh view. The mesh is drawn unindexed (three corners per face) so
// that per-face flags (flipped / stretched) and flat normals are plain vertex attributes.
// Colour comes from a "texture point" per corner: on the target its own position, on the
// source the image T(v) of the corner's vertex, so the checkerboard or colour field of the
// target is pulled back to the source and interpolated linearly inside each source face.

import { lookAt, multiply, orbitEye, perspective, bbox } from './math.js';

const VS = `#version 300 es
in vec3 a_pos; in vec3 a_tex; in vec3 a_normal; in float a_flag; in float a_value;
uniform mat4 u_mvp;
out vec3 v_tex; out vec3 v_normal; out float v_flag; out float v_value;
void main() {
  v_tex = a_tex; v_normal = a_normal; v_flag = a_flag; v_value = a_value;
  gl_Position = u_mvp * vec4(a_pos, 1.0);
}`;

// mode 0: checkerboard of side u_cell on the target; 1: colour field (bbox -> RGB);
// 2: heat map of v_value / u_vmax; 3: plain grey.
const FS = `#version 300 es
precision highp float;
in vec3 v_tex; in vec3 v_normal; in float v_flag; in float v_value;
uniform int u_mode; uniform float u_cell; uniform vec3 u_min; uniform vec3 u_max;
uniform float u_vmax; uniform int u_highlight; uniform vec3 u_view;
out vec4 colour;
vec3 heat(float t) {
  float x = clamp(t, 0.0, 1.0) * 4.0;
  vec3 s0 = vec3(0.1, 0.2, 0.9), s1 = vec3(0.0, 0.8, 0.9), s2 = vec3(0.1, 0.8, 0.2),
       s3 = vec3(0.95, 0.85, 0.1), s4 = vec3(0.9, 0.1, 0.1);
  if (x < 1.0) return mix(s0, s1, x);
  if (x < 2.0) return mix(s1, s2, x - 1.0);
  if (x < 3.0) return mix(s2, s3, x - 2.0);
  return mix(s3, s4, x - 3.0);
}
void main() {
  vec3 c;
  if (u_mode == 0) {
    vec3 k = floor(v_tex / u_cell);
    float s = mod(k.x + k.y + k.z, 2.0);
    c = s < 0.5 ? vec3(0.95, 0.95, 0.92) : vec3(0.12, 0.25, 0.55);
  } else if (u_mode == 1) {
    c = clamp((v_tex - u_min) / max(u_max - u_min, vec3(1e-12)), 0.0, 1.0);
  } else if (u_mode == 2) {
    c = v_value != v_value ? vec3(0.5) : heat(v_value / u_vmax);
  } else {
    c = vec3(0.75);
  }
  if (u_highlight == 1 && v_flag > 0.5) {
    c = v_flag < 1.5 ? vec3(1.0, 0.0, 1.0) : vec3(1.0, 0.55, 0.0);
  }
  float l = 0.35 + 0.65 * abs(dot(normalize(v_normal), u_view));
  colour = vec4(c * l, 1.0);
}`;

const PVS = `#version 300 es
in vec3 a_pos; uniform mat4 u_mvp; uniform float u_size;
void main() { gl_Position = u_mvp * vec4(a_pos, 1.0); gl_PointSize = u_size; }`;
const PFS = `#version 300 es
precision highp float; uniform vec3 u_colour; out vec4 colour;
void main() { vec2 d = gl_PointCoord - 0.5; if (dot(d, d) > 0.25) discard; colour = vec4(u_colour, 1.0); }`;

function compile(gl, vs, fs) {
  const p = gl.createProgram();
  for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
    const s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    gl.attachShader(p, s);
  }
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
  return p;
}

/// The cyclic permutation of the axes that brings axis `up` (0, 1, 2) to y, and its inverse.
export function upPermutation(up) {
  if (up === 2) return { p: (v) => [v[1], v[2], v[0]], inv: (w) => [w[2], w[0], w[1]], m: [0, 0, 1, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1] };
  if (up === 0) return { p: (v) => [v[2], v[0], v[1]], inv: (w) => [w[1], w[2], w[0]], m: [0, 1, 0, 0, 0, 0, 1, 0, 1, 0, 0, 0, 0, 0, 0, 1] };
  return { p: (v) => v, inv: (w) => w, m: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1] };
}

/// A shared orbit camera: yaw, pitch, zoom (distance in bounding-box diagonals), and the
/// mesh axis shown upwards.
export class Camera {
  constructor() {
    this.yaw = 0;
    this.pitch = 0.15;
    this.zoom = 1.05;
    this.up = 1;
    this.listeners = new Set();
  }
  changed() {
    for (const f of this.listeners) f();
  }
}

export class MeshView {
  /// `canvas`: an HTMLCanvasElement; `positions` (n x 3), `faces` (f x 3) of the mesh shown.
  constructor(canvas, positions, faces) {
    const gl = canvas.getContext('webgl2', { antialias: true, preserveDrawingBuffer: true });
    if (!gl) throw new Error('this browser has no WebGL2');
    this.gl = gl;
    this.canvas = canvas;
    this.positions = positions;
    this.faces = faces;
    this.box = bbox(positions);
    this.centre = [0, 1, 2].map((k) => 0.5 * (this.box.min[k] + this.box.max[k]));
    this.prog = compile(gl, VS, FS);
    this.pointProg = compile(gl, PVS, PFS);
    this.nCorners = faces.length;
    this.buffers = {};
    const pos = new Float32Array(3 * this.nCorners);
    const nrm = new Float32Array(3 * this.nCorners);
    for (let t = 0; t < faces.length / 3; t++) {
      const v = [faces[3 * t], faces[3 * t + 1], faces[3 * t + 2]];
      const p = v.map((i) => [positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]]);
      const e1 = [0, 1, 2].map((k) => p[1][k] - p[0][k]);
      const e2 = [0, 1, 2].map((k) => p[2][k] - p[0][k]);
      const n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
      for (let c = 0; c < 3; c++) {
        pos.set(p[c], 9 * t + 3 * c);
        nrm.set(n, 9 * t + 3 * c);
      }
    }
    this.vao = gl.createVertexArray();
    this.attribute('a_pos', pos, 3);
    this.attribute('a_normal', nrm, 3);
    this.setTexturePoints(positions);
    this.setFaceFlags(null);
    this.setValues(null);
    this.markers = [];
    this.mode = 0;
    this.cell = this.box.diag / 16;
    this.colourBox = this.box;
    this.vmax = 0.1;
    this.highlight = true;
    this.camera = new Camera();
  }

  attribute(name, data, size) {
    const gl = this.gl;
    gl.bindVertexArray(this.vao);
    const loc = gl.getAttribLocation(this.prog, name);
    if (!this.buffers[name]) this.buffers[name] = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, this.buffers[name]);
    gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
    if (loc >= 0) {
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, size, gl.FLOAT, false, 0, 0);
    }
  }

  /// Per-vertex points (n x 3) whose target colour each vertex shows.
  setTexturePoints(points) {
    const f = this.faces;
    const out = new Float32Array(3 * f.length);
    for (let i = 0; i < f.length; i++) {
      out[3 * i] = points[3 * f[i]];
      out[3 * i + 1] = points[3 * f[i] + 1];
      out[3 * i + 2] = points[3 * f[i] + 2];
    }
    this.attribute('a_tex', out, 3);
  }

  /// Per-face flags (f): 0 none, 1 flipped, 2 stretched; null clears them.
  setFaceFlags(flags) {
    const out = new Float32Array(this.nCorners);
    if (flags) for (let t = 0; t < flags.length; t++) out.fill(flags[t], 3 * t, 3 * t + 3);
    this.attribute('a_flag', out, 1);
  }

  /// Per-vertex values (n) for the heat map; null clears them.
  setValues(values) {
    const f = this.faces;
    const out = new Float32Array(f.length);
    if (values) for (let i = 0; i < f.length; i++) out[i] = values[f[i]];
    this.attribute('a_value', out, 1);
  }

  mvp() {
    const c = this.camera;
    const P = upPermutation(c.up);
    const centre = P.p(this.centre);
    const d = c.zoom * this.box.diag;
    const eye = orbitEye(centre, d, c.yaw, c.pitch);
    const aspect = this.canvas.width / Math.max(1, this.canvas.height);
    const proj = perspective(0.7, aspect, d * 0.05, d * 4);
    const view = lookAt(eye, centre, [0, 1, 0]);
    const dir = [0, 1, 2].map((k) => eye[k] - centre[k]);
    const l = Math.hypot(...dir);
    // Lighting is done in mesh coordinates: the view direction is taken back.
    const viewDir = P.inv(dir.map((x) => x / l));
    return { m: multiply(multiply(proj, view), new Float32Array(P.m)), viewDir };
  }

  draw() {
    const gl = this.gl;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.round(this.canvas.clientWidth * dpr);
    const h = Math.round(this.canvas.clientHeight * dpr);
    if (w > 0 && h > 0 && (this.canvas.width !== w || this.canvas.height !== h)) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    gl.viewport(0, 0, this.canvas.width, this.canvas.height);
    gl.clearColor(1, 1, 1, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    const { m, viewDir } = this.mvp();
    gl.useProgram(this.prog);
    const u = (n) => gl.getUniformLocation(this.prog, n);
    gl.uniformMatrix4fv(u('u_mvp'), false, m);
    gl.uniform1i(u('u_mode'), this.mode);
    gl.uniform1f(u('u_cell'), this.cell);
    gl.uniform3fv(u('u_min'), this.colourBox.min);
    gl.uniform3fv(u('u_max'), this.colourBox.max);
    gl.uniform1f(u('u_vmax'), this.vmax);
    gl.uniform1i(u('u_highlight'), this.highlight ? 1 : 0);
    gl.uniform3fv(u('u_view'), viewDir);
    gl.bindVertexArray(this.vao);
    gl.drawArrays(gl.TRIANGLES, 0, this.nCorners);
    if (this.markers.length) {
      gl.disable(gl.DEPTH_TEST);
      gl.useProgram(this.pointProg);
      const pu = (n) => gl.getUniformLocation(this.pointProg, n);
      gl.uniformMatrix4fv(pu('u_mvp'), false, m);
      gl.uniform1f(pu('u_size'), 12 * dpr);
      if (!this.markerVao) {
        this.markerVao = gl.createVertexArray();
        this.markerBuf = gl.createBuffer();
      }
      gl.bindVertexArray(this.markerVao);
      gl.bindBuffer(gl.ARRAY_BUFFER, this.markerBuf);
      const loc = gl.getAttribLocation(this.pointProg, 'a_pos');
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
      for (const mk of this.markers) {
        gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(mk.p), gl.DYNAMIC_DRAW);
        gl.uniform3fv(pu('u_colour'), mk.colour);
        gl.drawArrays(gl.POINTS, 0, 1);
      }
    }
  }

  /// The ray through canvas pixel (x, y) (CSS pixels): { o, d } in model coordinates.
  ray(x, y) {
    const c = this.camera;
    const P = upPermutation(c.up);
    const centre = P.p(this.centre);
    const d = c.zoom * this.box.diag;
    const eye = orbitEye(centre, d, c.yaw, c.pitch);
    const fwd = [0, 1, 2].map((k) => centre[k] - eye[k]);
    const fl = Math.hypot(...fwd);
    const f = fwd.map((v) => v / fl);
    let r = [f[1] * 0 - f[2] * 1, f[2] * 0 - f[0] * 0, f[0] * 1 - f[1] * 0];
    const rl = Math.hypot(...r) || 1;
    r = r.map((v) => v / rl);
    const up = [r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0]];
    const w = this.canvas.clientWidth;
    const h = this.canvas.clientHeight;
    const t = Math.tan(0.35);
    const sx = ((2 * x) / w - 1) * t * (w / h);
    const sy = (1 - (2 * y) / h) * t;
    const dir = [0, 1, 2].map((k) => f[k] + sx * r[k] + sy * up[k]);
    return { o: P.inv(eye), d: P.inv(dir) };
  }
}

/// Orbit (drag), zoom (wheel) on `canvas`, changing `getCamera()`; `onChange` redraws.
export function attachOrbit(canvas, getCamera) {
  let last = null;
  canvas.addEventListener('pointerdown', (e) => {
    last = [e.clientX, e.clientY];
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener('pointerup', () => {
    last = null;
  });
  canvas.addEventListener('pointermove', (e) => {
    if (!last) return;
    const c = getCamera();
    c.yaw -= (e.clientX - last[0]) * 0.01;
    c.pitch = Math.max(-1.5, Math.min(1.5, c.pitch + (e.clientY - last[1]) * 0.01));
    last = [e.clientX, e.clientY];
    c.changed();
  });
  canvas.addEventListener('wheel', (e) => {
    e.preventDefault();
    const c = getCamera();
    c.zoom = Math.max(0.3, Math.min(8, c.zoom * Math.exp(e.deltaY * 0.001)));
    c.changed();
  }, { passive: false });
}
