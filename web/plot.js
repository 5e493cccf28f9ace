// Line plots on a 2-D canvas: the geodesic error curves (fraction of points with error <= t)
// and the distortion curves r(t) of Eq. (10), one line per map.

export const MAP_COLOURS = {
  final: '#d62728',
  flow: '#1f77b4',
  initial: '#2ca02c',
  nn: '#7f7f7f',
};

/// series: [{ label, colour, points: [[x, y], ...] }]; opts: { title, xlabel, ylabel,
/// xmax, ymax, diagonal }.
export function plot(canvas, series, opts) {
  const dpr = window.devicePixelRatio || 1;
  const W = canvas.clientWidth || 320;
  const H = canvas.clientHeight || 220;
  canvas.width = W * dpr;
  canvas.height = H * dpr;
  const g = canvas.getContext('2d');
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, W, H);
  g.fillStyle = '#fff';
  g.fillRect(0, 0, W, H);
  const m = { l: 42, r: 8, t: 20, b: 32 };
  const pw = W - m.l - m.r;
  const ph = H - m.t - m.b;
  const xmax = opts.xmax ?? Math.max(1e-9, ...series.flatMap((s) => s.points.map((p) => p[0])));
  const ymax = opts.ymax ?? Math.max(1e-9, ...series.flatMap((s) => s.points.map((p) => p[1])));
  const X = (x) => m.l + (x / xmax) * pw;
  const Y = (y) => m.t + ph - (y / ymax) * ph;
  g.strokeStyle = '#999';
  g.lineWidth = 1;
  g.strokeRect(m.l, m.t, pw, ph);
  g.fillStyle = '#333';
  g.font = '11px sans-serif';
  g.fillText(opts.title || '', m.l, 13);
  g.fillText(opts.xlabel || '', m.l + pw / 2 - 20, H - 4);
  for (let k = 0; k <= 4; k++) {
    const x = (k * xmax) / 4;
    const y = (k * ymax) / 4;
    g.fillText(x.toPrecision(2), X(x) - 8, m.t + ph + 13);
    g.fillText(y.toPrecision(2), 2, Y(y) + 4);
  }
  if (opts.diagonal) {
    g.strokeStyle = '#ccc';
    g.setLineDash([4, 3]);
    g.beginPath();
    g.moveTo(X(0), Y(0));
    const d = Math.min(xmax, ymax);
    g.lineTo(X(d), Y(d));
    g.stroke();
    g.setLineDash([]);
  }
  let ly = m.t + 12;
  for (const s of series) {
    g.strokeStyle = s.colour;
    g.lineWidth = 1.6;
    g.beginPath();
    s.points.forEach(([x, y], i) => {
      const px = X(Math.min(x, xmax));
      const py = Y(Math.min(y, ymax));
      if (i === 0) g.moveTo(px, py);
      else g.lineTo(px, py);
    });
    g.stroke();
    g.fillStyle = s.colour;
    g.fillText(s.label, m.l + pw - 90, ly);
    ly += 13;
  }
}
