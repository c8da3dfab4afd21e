// A small time plot of realized against planned least coverage (the last few minutes).
//
// Points come from the `coverage` events (one a second); the plot keeps WINDOW_S seconds and
// redraws at most once a second. The planned line is dashed, the realized one solid; the
// band where the realized falls below the plan is tinted.

const WINDOW_S = 600;

export class Sparkline {
  constructor(canvas) {
    this.canvas = canvas;
    this.points = []; // {t: ms, realized, planned}
  }

  clear() {
    this.points = [];
    this.draw();
  }

  add(at, realized, planned) {
    const t = at ? Date.parse(at) : Date.now();
    this.points.push({ t, realized, planned });
    const cut = t - WINDOW_S * 1000;
    while (this.points.length && this.points[0].t < cut) this.points.shift();
    this.draw();
  }

  draw() {
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth || 300;
    const h = c.clientHeight || 48;
    if (c.width !== Math.round(w * dpr)) c.width = Math.round(w * dpr);
    if (c.height !== Math.round(h * dpr)) c.height = Math.round(h * dpr);
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const pts = this.points;
    c.dataset.points = String(pts.length);
    if (pts.length < 2) return;
    const t1 = pts[pts.length - 1].t;
    const t0 = Math.min(pts[0].t, t1 - 60_000);
    const top = Math.max(...pts.map((p) => Math.max(p.realized, p.planned)), 1e-6) * 1.1;
    const x = (t) => ((t - t0) / (t1 - t0)) * (w - 2) + 1;
    const y = (v) => h - 2 - (v / top) * (h - 4);
    // below-plan tint
    g.fillStyle = "rgba(239, 68, 68, 0.25)";
    for (let i = 1; i < pts.length; i++) {
      const p = pts[i];
      if (p.realized < 0.98 * p.planned) g.fillRect(x(pts[i - 1].t), 0, Math.max(1, x(p.t) - x(pts[i - 1].t)), h);
    }
    const line = (key, colour, dash) => {
      g.beginPath();
      g.setLineDash(dash);
      g.strokeStyle = colour;
      g.lineWidth = 1.5;
      pts.forEach((p, i) => (i ? g.lineTo(x(p.t), y(p[key])) : g.moveTo(x(p.t), y(p[key]))));
      g.stroke();
    };
    line("planned", "#8a99ad", [4, 3]);
    line("realized", "#38bdf8", []);
    g.setLineDash([]);
  }
}
