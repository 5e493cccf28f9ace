// The flowmatch viewer: run page (upload, validate, options, post, poll, cancel), job list, and
// the result viewer (`?job=ID`). It talks to the public API only (api.js).
// window.__viewer exposes the state the browser test reads (tests/viewer.rs).

import { Api } from './api.js';
import { MeshView, Camera, attachOrbit } from './gl.js';
import * as M from './math.js';
import { plot, MAP_COLOURS } from './plot.js';
import { parseResult } from './result.js';
import { parseMapFile, jobOptions } from './inputs.js';

const $ = (id) => document.getElementById(id);
const status = { state: 'starting', error: null, tti_ms: null, job: null, stats: null };
window.__viewer = status;

function api() {
  return new Api($('server').value.trim() || pageBase(), $('key').value);
}

/// This page's server: the directory of the page (`/` or `/prefix/`).
function pageBase() {
  return location.origin + location.pathname.replace(/\/(viewer)?$/, '').replace(/\/$/, '');
}

function setup() {
  for (const id of ['server', 'key']) {
    const v = localStorage.getItem(`flowmatch.${id}`);
    if (v) $(id).value = v;
    $(id).addEventListener('change', () => localStorage.setItem(`flowmatch.${id}`, $(id).value));
  }
  const q = new URLSearchParams(location.search);
  if (q.get('job')) return openJob(q.get('job'));
  if (q.get('page') === 'jobs') {
    $('jobs-page').hidden = false;
    return listJobs($('jobs-list'));
  }
  $('run-page').hidden = false;
  setupRun();
  listJobs($('jobs-inline'));
}

// ---------------- job list ----------------

function esc(s) {
  return String(s ?? '').replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' })[c]);
}

async function listJobs(el) {
  try {
    const a = api();
    const first = await a.jobs(1, 0);
    const limit = 20;
    const page = await a.jobs(limit, Math.max(0, first.total - limit));
    const rows = page.items.reverse().map((j) => {
      const link = `./viewer?job=${encodeURIComponent(j.id)}`;
      const progress = j.status === 'processing' ? `${j.stage ?? ''} ${Math.round(100 * (j.progress ?? 0))}%` : '';
      const err = j.error ? esc(`${j.error.code}: ${j.error.message}`) : '';
      return `<tr><td><a href="${link}">${esc(j.id.slice(0, 8))}</a></td>` +
        `<td class="status-${esc(j.status)}">${esc(j.status)}</td><td>${esc(j.enqueued_at)}</td>` +
        `<td>${j.duration_s != null ? j.duration_s.toFixed(1) + ' s' : ''}</td><td>${esc(progress)} ${err}</td></tr>`;
    });
    el.innerHTML = page.total === 0 ? 'No jobs yet.' :
      `<table><tr><th>job</th><th>status</th><th>enqueued</th><th>duration</th><th></th></tr>${rows.join('')}</table>` +
      `<p>${page.total} jobs in all (newest first).</p>`;
    status.state = status.state === 'starting' ? 'listed' : status.state;
  } catch (e) {
    el.innerHTML = `<span class="error">${esc(e.message)}</span>`;
  }
}

// ---------------- run page ----------------

const uploaded = { source: null, target: null };

function report(m) {
  const w = m.warnings.map((x) => `<div class="warn">warning: ${esc(x)}</div>`).join('');
  return `<div>id ${esc(m.id)}: ${m.vertices} vertices, ${m.faces} faces, ${m.components} component(s), ` +
    `${m.boundary_loops} boundary loop(s), genus ${m.genus}, area ${m.area.toPrecision(4)}` +
    (m.removed_unreferenced_vertices || m.removed_duplicate_faces ?
      `; removed ${m.removed_unreferenced_vertices} unreferenced vertices, ${m.removed_duplicate_faces} duplicate faces` : '') +
    `</div>${w}`;
}

async function upload(role, file) {
  const el = $(`report-${role}`);
  el.textContent = `uploading ${file.name} (${file.size} bytes)...`;
  uploaded[role] = null;
  $('post').disabled = true;
  try {
    const m = await api().uploadMesh(file);
    uploaded[role] = m;
    el.innerHTML = `<b>${esc(file.name)}</b> ${report(m)}`;
  } catch (e) {
    el.innerHTML = `<span class="error">${esc(file.name)}: ${esc(e.message)}</span>`;
  }
  $('post').disabled = !(uploaded.source && uploaded.target);
}

function setupRun() {
  for (const role of ['source', 'target']) {
    const drop = $(`drop-${role}`);
    drop.addEventListener('dragover', (e) => {
      e.preventDefault();
      drop.classList.add('over');
    });
    drop.addEventListener('dragleave', () => drop.classList.remove('over'));
    drop.addEventListener('drop', (e) => {
      e.preventDefault();
      drop.classList.remove('over');
      if (e.dataTransfer.files.length) upload(role, e.dataTransfer.files[0]);
    });
    $(`file-${role}`).addEventListener('change', (e) => {
      if (e.target.files.length) upload(role, e.target.files[0]);
    });
  }
  $('gt-kind').addEventListener('change', () => {
    $('file-gt').hidden = $('gt-kind').value !== 'file';
  });
  $('post').addEventListener('click', postJob);
}

async function readMap(input, what) {
  const f = input.files[0];
  if (!f) return undefined;
  return parseMapFile(f.name, await f.text(), what);
}

async function postJob() {
  $('run-error').textContent = '';
  let body;
  try {
    body = {
      source: uploaded.source.id,
      target: uploaded.target.id,
      options: jobOptions({
        k: $('opt-k').value,
        fields: $('opt-fields').value,
        maxIters: $('opt-max-iters').value,
        zoomout: $('opt-zoomout').checked,
        refine: $('opt-refine').checked,
        metrics: $('opt-metrics').checked,
      }),
    };
    const init = await readMap($('file-init'), 'initial_map');
    if (init) body.initial_map = init;
    const gt = $('gt-kind').value;
    if (gt === 'identity') body.ground_truth = 'identity';
    if (gt === 'file') {
      const g = await readMap($('file-gt'), 'ground_truth');
      if (!g) throw new Error('choose a ground-truth file');
      body.ground_truth = g;
    }
  } catch (e) {
    $('run-error').textContent = e.message;
    return;
  }
  try {
    const job = await api().createJob(body);
    status.job = job.id;
    poll(job.id);
  } catch (e) {
    $('run-error').textContent = e.message;
  }
}

async function poll(id) {
  const cancel = $('cancel');
  cancel.hidden = false;
  cancel.onclick = async () => {
    try {
      await api().cancel(id);
    } catch (e) {
      $('run-error').textContent = e.message;
    }
  };
  const bar = $('job-progress');
  bar.hidden = false;
  for (;;) {
    let j;
    try {
      j = await api().job(id);
    } catch (e) {
      $('run-error').textContent = e.message;
      await new Promise((r) => setTimeout(r, 2000));
      continue;
    }
    const where = j.status === 'enqueued' ? ` (position ${j.queue_position})` :
      j.status === 'processing' ? `: ${j.stage ?? 'starting'} ${Math.round(100 * (j.progress ?? 0))}%` : '';
    $('job-status').textContent = `job ${id}: ${j.status}${where}`;
    bar.value = j.progress ?? 0;
    status.jobStatus = j.status;
    if (['succeeded', 'failed', 'canceled'].includes(j.status)) {
      cancel.hidden = true;
      if (j.status === 'succeeded') {
        history.pushState(null, '', `./viewer?job=${encodeURIComponent(id)}`);
        $('run-page').hidden = true;
        openJob(id);
      } else if (j.error) {
        $('run-error').textContent = `${j.error.code}: ${j.error.message}`;
      }
      return;
    }
    await new Promise((r) => setTimeout(r, 500));
  }
}

// ---------------- viewer ----------------

const MAPS = ['final', 'flow', 'initial', 'nn'];

/// Everything shown for one map: images T(v) (n x 3), face flags, per-vertex error.
function mapData(r, kind, target) {
  const a = r.arrays;
  let images;
  let normals;
  if (kind === 'nn') {
    images = M.gather(a.target_vertices, a.nn_vertex);
    normals = M.gather(target.vertexNormals, a.nn_vertex);
  } else {
    images = M.interpolate(a.target_vertices, a.target_faces, a[`${kind}_face`], a[`${kind}_bary`]);
    normals = M.imageNormalsOfFaces(target.faceNormals, a[`${kind}_face`]);
  }
  const q = M.faceQuality(a.source_vertices, a.source_faces, images, normals, r.areaN, r.areaM);
  const flags = new Uint8Array(q.flipped.length);
  let flipped = 0;
  let stretched = 0;
  for (let t = 0; t < flags.length; t++) {
    if (q.flipped[t]) {
      flags[t] = 1;
      flipped++;
    } else if (q.stretch[t] > 5) {
      flags[t] = 2;
      stretched++;
    }
  }
  let error = null;
  if (a.error_source && a[`error_${kind}`]) {
    error = M.spreadValues(a.source_vertices, a.error_source, a[`error_${kind}`], 4);
  }
  return { images, flags, flipped, stretched, error };
}

function metricsOf(result, kind) {
  const m = result.metrics || {};
  const key = kind === 'final' ? (m.refine ? 'refine' : 'flow') : kind;
  return m[key];
}

async function openJob(id) {
  $('viewer-page').hidden = false;
  status.state = 'loading';
  status.job = id;
  $('job-title').textContent = `job ${id}`;
  try {
    const a = api();
    const job = await a.job(id);
    if (job.status !== 'succeeded') {
      throw new Error(`job ${id} is ${job.status}${job.error ? `: ${job.error.code}: ${job.error.message}` : ''}`);
    }
    const r = parseResult(await a.resultBin(id));
    showResult(r);
  } catch (e) {
    status.state = 'error';
    status.error = e.message;
    $('viewer-error').textContent = e.message;
  }
}

function showResult(r) {
  const a = r.arrays;
  const target = {
    faceNormals: M.faceNormals(a.target_vertices, a.target_faces).normals,
    vertexNormals: M.vertexNormals(a.target_vertices, a.target_faces),
  };
  r.areaN = M.faceNormals(a.source_vertices, a.source_faces).area;
  r.areaM = M.faceNormals(a.target_vertices, a.target_faces).area;
  const src = new MeshView($('view-source'), a.source_vertices, a.source_faces);
  const tgt = new MeshView($('view-target'), a.target_vertices, a.target_faces);
  // Colours are defined on the target: both views use the target's box and cell size.
  src.colourBox = tgt.box;
  // Up: the target's longest bounding-box axis; looking along its shortest other axis.
  const ext = [0, 1, 2].map((k) => tgt.box.max[k] - tgt.box.min[k]);
  const up = ext.indexOf(Math.max(...ext));
  const others = [0, 1, 2].filter((k) => k !== up);
  const thin = ext[others[0]] < ext[others[1]] ? others[0] : others[1];
  // After the permutation that brings `up` to y, the axis after `up` is z, the one before x.
  const yaw = thin === (up + 1) % 3 ? 0 : Math.PI / 2;
  const cams = [new Camera(), new Camera(), new Camera()];
  for (const c of cams) {
    c.up = up;
    c.yaw = yaw;
  }
  const [shared, ...own] = cams;
  const views = [src, tgt];
  const cache = {};
  const data = (kind) => (cache[kind] ??= mapData(r, kind, target));
  const hasError = !!a.error_source;
  if (!hasError) {
    $('colour-kind').querySelector('option[value=error]').disabled = true;
  }
  let frame = 0;
  const redraw = () => {
    if (frame) return;
    frame = requestAnimationFrame(() => {
      frame = 0;
      src.draw();
      tgt.draw();
    });
  };
  const setCameras = () => {
    const linked = $('link').checked;
    views.forEach((v, i) => {
      v.camera = linked ? shared : own[i];
    });
    for (const c of [shared, ...own]) c.listeners = new Set([redraw]);
  };
  const update = () => {
    const kind = $('map-kind').value;
    const colour = $('colour-kind').value;
    const d = data(kind);
    src.setTexturePoints(d.images);
    src.setFaceFlags(d.flags);
    src.setValues(d.error);
    const cells = Number($('cell').value);
    for (const v of views) {
      v.cell = tgt.box.diag / cells;
      v.highlight = $('highlight').checked;
      v.vmax = 0.1;
    }
    src.mode = colour === 'checker' ? 0 : colour === 'field' ? 1 : 2;
    tgt.mode = colour === 'error' ? 3 : src.mode;
    const m = metricsOf(r.result, kind);
    const err = m && m.geodesic_error ? `, mean geodesic error ${m.geodesic_error.mean.toFixed(4)} (${m.geodesic_error.n_points} points)` : '';
    $('stats').textContent = `${kind}: ${d.flipped} flipped faces (magenta), ${d.stretched} faces stretched > 5 (orange) of ${a.source_faces.length / 3}${err}`;
    $('legend').textContent = colour === 'error' ?
      `heat map: geodesic error / sqrt(area) from 0 (blue) to ${src.vmax} (red) at the ${a.error_source.length} evaluated points, ` +
      'spread to the other source vertices by inverse-distance weighting of the 4 nearest' : '';
    status.stats = { map: kind, colour, flipped: d.flipped, stretched: d.stretched, faces: a.source_faces.length / 3 };
    redraw();
  };
  for (const id of ['map-kind', 'colour-kind', 'cell', 'highlight']) $(id).addEventListener('input', update);
  $('link').addEventListener('change', () => {
    setCameras();
    redraw();
  });
  views.forEach((v) => attachOrbit(v.canvas, () => v.camera));
  setCameras();
  // Hover: the source point under the cursor and its image on the target.
  src.canvas.addEventListener('mousemove', (e) => {
    const rect = src.canvas.getBoundingClientRect();
    const { o, d } = src.ray(e.clientX - rect.left, e.clientY - rect.top);
    const hit = M.raycast(a.source_vertices, a.source_faces, o, d);
    if (!hit) {
      src.markers = [];
      tgt.markers = [];
      $('hover').textContent = '';
      redraw();
      return;
    }
    const c = hit.bary.indexOf(Math.max(...hit.bary));
    const v = a.source_faces[3 * hit.face + c];
    const img = data($('map-kind').value).images;
    const p = [img[3 * v], img[3 * v + 1], img[3 * v + 2]];
    src.markers = [{ p: [a.source_vertices[3 * v], a.source_vertices[3 * v + 1], a.source_vertices[3 * v + 2]], colour: [1, 0.1, 0.1] }];
    tgt.markers = [{ p, colour: [1, 0.1, 0.1] }];
    $('hover').textContent = `source vertex ${v} -> target point (${p.map((x) => x.toFixed(3)).join(', ')})`;
    status.hover = { vertex: v, image: p };
    redraw();
  });
  update();
  plots(r);
  src.draw();
  tgt.draw();
  status.views = { source: src, target: tgt };
  status.tti_ms = performance.now();
  status.state = 'ready';
}

function plots(r) {
  const series = (f) => MAPS.map((k) => {
    const m = metricsOf(r.result, k);
    const pts = m ? f(m) : null;
    return pts ? { label: k, colour: MAP_COLOURS[k], points: pts } : null;
  }).filter(Boolean);
  const err = series((m) => m.geodesic_error && m.geodesic_error.curve);
  const dist = series((m) => m.distortion && m.distortion.t.map((t, i) => [t, m.distortion.r[i]]));
  if (err.length) {
    plot($('plot-error'), err, { title: 'geodesic error: fraction of points with error <= t', xlabel: 't', xmax: 0.25, ymax: 1 });
  } else {
    $('plot-error').hidden = true;
  }
  if (dist.length) {
    plot($('plot-distortion'), dist, { title: 'distortion r(t) (Eq. 10)', xlabel: 't (source geodesic / sqrt(area))', diagonal: true });
  } else {
    $('plot-distortion').hidden = true;
  }
}

/// Pixel statistics of a canvas, for the browser test: non-background pixels, distinct
/// colours (quantised to 4 bits per channel), magenta (flip highlight) pixels.
status.canvasStats = (id) => {
  const c = $(id);
  const o = document.createElement('canvas');
  o.width = c.width;
  o.height = c.height;
  const g = o.getContext('2d');
  g.drawImage(c, 0, 0);
  const px = g.getImageData(0, 0, o.width, o.height).data;
  let drawn = 0;
  let magenta = 0;
  const colours = new Set();
  for (let i = 0; i < px.length; i += 4) {
    const [r, gg, b] = [px[i], px[i + 1], px[i + 2]];
    if (r > 250 && gg > 250 && b > 250) continue;
    drawn++;
    colours.add(((r >> 4) << 8) | ((gg >> 4) << 4) | (b >> 4));
    if (r > 2 * gg + 40 && b > 2 * gg + 40) magenta++;
  }
  return { width: o.width, height: o.height, drawn, distinct: colours.size, magenta };
};

/// Set a control of the viewer and apply it (for the browser test and the screenshot script).
status.set = (id, value) => {
  const el = $(id);
  if (el.type === 'checkbox') el.checked = value;
  else el.value = value;
  el.dispatchEvent(new Event(el.type === 'checkbox' && id === 'link' ? 'change' : 'input'));
  return true;
};

setup();
