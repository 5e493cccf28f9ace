// The public HTTP API of a flowmatch server (openapi.yaml), from the browser. `base` is the
// server's URL (this page's server by default, or another one: cross-origin requests need that
// server to allow this origin by CORS); `key`, when set, is sent as `Authorization: Bearer KEY`.

export class ApiError extends Error {
  constructor(status, problem) {
    super(problem && problem.detail ? `${problem.code || status}: ${problem.detail}` : `HTTP ${status}`);
    this.status = status;
    this.problem = problem;
  }
}

export class Api {
  constructor(base, key) {
    this.base = (base || '').replace(/\/+$/, '');
    this.key = key || '';
  }

  headers(extra = {}) {
    const h = { ...extra };
    if (this.key) h.Authorization = `Bearer ${this.key}`;
    return h;
  }

  async request(method, path, { body, headers, as = 'json' } = {}) {
    let r;
    try {
      r = await fetch(this.base + path, { method, body, headers: this.headers(headers), mode: 'cors' });
    } catch (e) {
      throw new ApiError(0, { code: 'network', detail: `${method} ${this.base + path}: ${e.message}` });
    }
    if (!r.ok) {
      let problem = null;
      try {
        problem = await r.json();
      } catch (_) {
        problem = { detail: `${method} ${path}: HTTP ${r.status}` };
      }
      throw new ApiError(r.status, problem);
    }
    if (as === 'json') return r.json();
    if (as === 'buffer') return r.arrayBuffer();
    return r.text();
  }

  /// Upload a mesh file (File or Blob); the format is sniffed from the name, else the bytes.
  uploadMesh(file) {
    const ext = (file.name || '').toLowerCase().split('.').pop();
    const q = ['obj', 'off', 'ply'].includes(ext) ? `?format=${ext}` : '';
    return this.request('POST', `/v1/meshes${q}`, {
      body: file,
      headers: { 'Content-Type': 'application/octet-stream' },
    });
  }

  createJob(body) {
    return this.request('POST', '/v1/jobs', {
      body: JSON.stringify(body),
      headers: { 'Content-Type': 'application/json' },
    });
  }

  job(id) {
    return this.request('GET', `/v1/jobs/${encodeURIComponent(id)}`);
  }

  jobs(limit = 20, offset = 0) {
    return this.request('GET', `/v1/jobs?limit=${limit}&offset=${offset}`);
  }

  mesh(id) {
    return this.request('GET', `/v1/meshes/${encodeURIComponent(id)}`);
  }

  cancel(id) {
    return this.request('POST', `/v1/jobs/${encodeURIComponent(id)}/cancel`);
  }

  resultBin(id) {
    return this.request('GET', `/v1/jobs/${encodeURIComponent(id)}/result?format=bin`, { as: 'buffer' });
  }
}
