// A small strip-chart plotter on a canvas: fixed-size ring buffers, min/max decimation per
// pixel column, redrawn at most once per animation frame when new data arrived.

const css = (name) => getComputedStyle(document.documentElement).getPropertyValue(name).trim();

export class StripChart {
  /**
   * strips: [{ title, unit, series: [{ key, color }], range?: [lo, hi] }]
   * capacity: samples kept (per series).
   */
  constructor(canvas, strips, capacity = 60000) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.strips = strips;
    this.capacity = capacity;
    this.t = new Float64Array(capacity);
    this.data = {};
    for (const s of strips) for (const ser of s.series) this.data[ser.key] = new Float32Array(capacity);
    this.head = 0;   // next write index
    this.count = 0;
    this.windowS = 30;
    this.dirty = true;
    this.colors = { text: css("--text"), muted: css("--muted"), line: css("--line") };
    new ResizeObserver(() => { this.dirty = true; }).observe(canvas);
    const loop = () => { if (this.dirty) this.draw(); requestAnimationFrame(loop); };
    requestAnimationFrame(loop);
  }

  push(tS, values) {
    const i = this.head;
    this.t[i] = tS;
    for (const key in this.data) this.data[key][i] = values[key] ?? NaN;
    this.head = (i + 1) % this.capacity;
    this.count = Math.min(this.count + 1, this.capacity);
    this.dirty = true;
  }

  setWindow(seconds) { this.windowS = seconds; this.dirty = true; }

  draw() {
    this.dirty = false;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr));
    const h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
    if (this.canvas.width !== w || this.canvas.height !== h) { this.canvas.width = w; this.canvas.height = h; }
    const { ctx } = this;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const left = 52 * dpr;
    const right = 10 * dpr;
    const gap = 14 * dpr;
    const bottom = 16 * dpr;
    const n = this.strips.length;
    const stripH = (h - bottom - gap * (n + 1)) / n;
    const plotW = w - left - right;
    const tEnd = this.count ? this.t[(this.head - 1 + this.capacity) % this.capacity] : 0;
    const tStart = tEnd - this.windowS;
    // Index range inside the window (the buffer is time-ordered from the oldest).
    const oldest = (this.head - this.count + this.capacity) % this.capacity;
    let first = 0;
    let lo = 0;
    let hi = this.count;
    while (lo < hi) {  // binary search the first sample at or after tStart
      const mid = (lo + hi) >> 1;
      if (this.t[(oldest + mid) % this.capacity] < tStart) lo = mid + 1; else hi = mid;
    }
    first = lo;
    ctx.font = `${10 * dpr}px system-ui, sans-serif`;
    this.strips.forEach((strip, k) => {
      const top = gap + k * (stripH + gap);
      // Range: fixed, or the data's own (padded).
      let [ymin, ymax] = strip.range || [Infinity, -Infinity];
      if (!strip.range) {
        for (const ser of strip.series) {
          const arr = this.data[ser.key];
          for (let j = first; j < this.count; j++) {
            const v = arr[(oldest + j) % this.capacity];
            if (v < ymin) ymin = v;
            if (v > ymax) ymax = v;
          }
        }
        if (!Number.isFinite(ymin)) { ymin = 0; ymax = 1; }
        const padY = Math.max((ymax - ymin) * 0.1, strip.minSpan ?? 1);
        ymin -= padY; ymax += padY;
      }
      const yOf = (v) => top + stripH - ((v - ymin) / (ymax - ymin)) * stripH;
      ctx.fillStyle = "rgba(255,255,255,0.02)";
      ctx.fillRect(left, top, plotW, stripH);
      ctx.strokeStyle = "rgba(255,255,255,0.07)";
      ctx.lineWidth = 1;
      ctx.fillStyle = this.colors.muted;
      ctx.textAlign = "right";
      ctx.textBaseline = "middle";
      for (const frac of [0, 0.5, 1]) {
        const v = ymin + (ymax - ymin) * frac;
        const y = yOf(v);
        ctx.beginPath(); ctx.moveTo(left, y); ctx.lineTo(left + plotW, y); ctx.stroke();
        ctx.fillText(fmt(v), left - 5 * dpr, y);
      }
      ctx.textAlign = "left";
      ctx.textBaseline = "top";
      ctx.fillStyle = this.colors.text;
      ctx.fillText(`${strip.title} (${strip.unit})`, left + 6 * dpr, top + 4 * dpr);
      ctx.save();
      ctx.beginPath(); ctx.rect(left, top, plotW, stripH); ctx.clip();
      for (const ser of strip.series) {
        this.drawSeries(this.data[ser.key], ser.color, first, oldest, tStart, plotW, left, yOf, dpr);
      }
      ctx.restore();
    });
    // Time axis.
    ctx.fillStyle = this.colors.muted;
    ctx.textBaseline = "bottom";
    ctx.textAlign = "center";
    const step = this.windowS <= 10 ? 2 : this.windowS <= 30 ? 5 : 20;
    for (let s = 0; s <= this.windowS; s += step) {
      const x = left + plotW - (s / this.windowS) * plotW;
      ctx.fillText(s ? `−${s} s` : "now", x, h);
    }
  }

  drawSeries(arr, color, first, oldest, tStart, plotW, left, yOf, dpr) {
    const { ctx } = this;
    ctx.strokeStyle = color;
    ctx.lineWidth = 1.5 * dpr;
    ctx.beginPath();
    let col = -1;
    let cmin = 0;
    let cmax = 0;
    let started = false;
    const flush = () => {
      if (col < 0) return;
      const x = left + col;
      if (!started) { ctx.moveTo(x, yOf(cmin)); started = true; } else ctx.lineTo(x, yOf(cmin));
      if (cmax !== cmin) ctx.lineTo(x, yOf(cmax));
    };
    for (let j = first; j < this.count; j++) {
      const idx = (oldest + j) % this.capacity;
      const v = arr[idx];
      if (Number.isNaN(v)) continue;
      const c = Math.floor(((this.t[idx] - tStart) / this.windowS) * plotW);
      if (c !== col) { flush(); col = c; cmin = v; cmax = v; } else {
        if (v < cmin) cmin = v;
        if (v > cmax) cmax = v;
      }
    }
    flush();
    ctx.stroke();
  }
}

function fmt(v) {
  const a = Math.abs(v);
  return a >= 100 ? v.toFixed(0) : a >= 10 ? v.toFixed(1) : v.toFixed(2);
}
