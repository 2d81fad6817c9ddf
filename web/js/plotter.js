// A strip-chart plotter on a canvas: fixed-size ring buffers, min/max decimation per pixel
// column, redrawn at most once per animation frame when something changed.
//
// Times are the daemon's clock (Unix seconds, the shape stream's `t`), so the history the
// daemon kept (GET /api/signals) and the live stream share one axis. The view follows the
// newest sample ("live") until it is frozen, panned or zoomed into the past; then it stays put
// while data keep arriving.

import { redrawWhenDirty } from "./redraw.js";

const css = (name) => getComputedStyle(document.documentElement).getPropertyValue(name).trim();

export const MIN_WINDOW_S = 1;
export const MAX_WINDOW_S = 1800;

/** Ticks at 1, 2 or 5 × 10^k covering [lo, hi], about `count` of them. */
export function niceTicks(lo, hi, count = 4) {
  if (!(hi > lo)) return { step: 1, ticks: [lo] };
  const raw = (hi - lo) / Math.max(1, count);
  const mag = 10 ** Math.floor(Math.log10(raw));
  // The 1-2-5 step whose tick count comes closest to count + 1 (the finer one on a tie).
  const ticksOf = (st) => Math.floor(hi / st + 1e-9) - Math.ceil(lo / st - 1e-9) + 1;
  const step = [0.5, 1, 2, 5, 10].map((m) => m * mag)
    .reduce((best, st) => (Math.abs(ticksOf(st) - count - 1) < Math.abs(ticksOf(best) - count - 1) ? st : best));
  const ticks = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) {
    ticks.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  }
  return { step, ticks };
}

/** A tick label with as many decimals as its step needs (0.5 → 1 decimal, 20 → none). */
export function tickLabel(v, step) {
  const decimals = Math.max(0, Math.min(4, -Math.floor(Math.log10(step) + 1e-9)));
  return v.toFixed(decimals);
}

export class StripChart {
  /**
   * strips: [{ title, unit, series: [{ key, label, color }], range?: [lo, hi], minSpan? }]
   * capacity: samples kept (per series) in the browser.
   */
  constructor(canvas, strips, capacity = 150000) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.strips = strips;
    this.capacity = capacity;
    this.t = new Float64Array(capacity);
    this.data = {};
    this.visible = {};
    for (const s of strips) {
      for (const ser of s.series) {
        this.data[ser.key] = new Float32Array(capacity);
        this.visible[ser.key] = true;
      }
    }
    this.head = 0;   // next write index
    this.count = 0;
    this.windowS = 30;
    this.live = true;
    this.viewEnd = 0;       // used when not live
    this.pending = null;    // live samples held while the history loads
    this.dirty = true;
    this.onView = () => {};
    this.colors = { text: css("--text"), muted: css("--muted"), line: css("--line") };
    new ResizeObserver(() => { this.dirty = true; }).observe(canvas);
    this.attachPointer();
    redrawWhenDirty(this);
  }

  get newest() { return this.count ? this.t[(this.head - 1 + this.capacity) % this.capacity] : 0; }
  get oldest() { return this.count ? this.t[(this.head - this.count + this.capacity) % this.capacity] : 0; }
  /** The time (s) at the right edge of the view. */
  get end() { return this.live ? this.newest : this.viewEnd; }

  push(tS, values) {
    if (this.pending) {
      this.pending.push([tS, values]);
      if (this.pending.length > 20000) this.loadHistory(null, {});  // the history never came
      return;
    }
    if (this.count && tS < this.newest) return;  // the ring is kept in time order
    const i = this.head;
    this.t[i] = tS;
    for (const key in this.data) this.data[key][i] = values[key] ?? NaN;
    this.head = (i + 1) % this.capacity;
    this.count = Math.min(this.count + 1, this.capacity);
    this.dirty = true;
  }

  /** Hold live samples until loadHistory() (which puts the past before them). */
  holdLive() { this.pending ??= []; }

  /** The daemon's history (GET /api/signals): each bucket's low and high become two points, so
   *  the min/max drawing shows the same envelope; then the held live samples that are newer. */
  loadHistory(page, keys) {
    const held = this.pending || [];
    this.pending = null;
    this.head = 0;
    this.count = 0;
    if (page && Array.isArray(page.t)) {
      const s = page.signals || {};
      for (let i = 0; i < page.t.length; i++) {
        const low = {};
        const high = {};
        for (const [key, name] of Object.entries(keys)) {
          const series = s[name];
          if (!series) continue;
          low[key] = series.low[i];
          high[key] = series.high ? series.high[i] : series.low[i];
        }
        this.push(page.t[i], low);
        if (series0High(page)) this.push(page.t[i], high);
      }
    }
    for (const [t, v] of held) this.push(t, v);
    this.dirty = true;
  }

  setVisible(key, on) { this.visible[key] = on; this.dirty = true; }

  setWindow(seconds) {
    this.windowS = Math.max(MIN_WINDOW_S, Math.min(MAX_WINDOW_S, seconds));
    this.changed();
  }

  /** Zoom by `factor` (< 1 zooms in) keeping the time under `anchor` (0 left .. 1 right). */
  zoom(factor, anchor = 1) {
    const end = this.end;
    const at = end - this.windowS * (1 - anchor);
    const windowS = Math.max(MIN_WINDOW_S, Math.min(MAX_WINDOW_S, this.windowS * factor));
    const newEnd = at + windowS * (1 - anchor);
    this.windowS = windowS;
    if (!this.live || anchor < 1) this.setEnd(newEnd);
    this.changed();
  }

  /** Move the view by `seconds` (negative: into the past); leaves live mode. */
  pan(seconds) { this.setEnd(this.end + seconds); this.changed(); }

  setEnd(t) {
    const newest = this.newest;
    if (t >= newest) { this.live = true; return; }
    this.live = false;
    this.viewEnd = Math.max(t, this.oldest + Math.min(this.windowS, newest - this.oldest));
  }

  freeze() { if (this.live) { this.viewEnd = this.newest; this.live = false; this.changed(); } }
  goLive() { this.live = true; this.changed(); }
  changed() { this.dirty = true; this.onView(this); }

  attachPointer() {
    const c = this.canvas;
    c.addEventListener("wheel", (e) => {
      e.preventDefault();
      const r = c.getBoundingClientRect();
      const left = 52;
      const anchor = Math.max(0, Math.min(1, (e.clientX - r.left - left) / Math.max(1, r.width - left - 10)));
      this.zoom(e.deltaY > 0 ? 1.25 : 0.8, anchor);
    }, { passive: false });
    let drag = null;
    c.addEventListener("pointerdown", (e) => {
      drag = { x: e.clientX, end: this.end, width: c.getBoundingClientRect().width - 62 };
      c.setPointerCapture(e.pointerId);
    });
    c.addEventListener("pointermove", (e) => {
      if (!drag) return;
      const dt = ((e.clientX - drag.x) / Math.max(1, drag.width)) * this.windowS;
      if (Math.abs(e.clientX - drag.x) < 3) return;
      this.setEnd(drag.end - dt);
      this.changed();
    });
    const up = () => { drag = null; };
    c.addEventListener("pointerup", up);
    c.addEventListener("pointercancel", up);
    c.addEventListener("dblclick", () => this.goLive());
  }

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
    const shown = this.strips.filter((s) => s.series.some((ser) => this.visible[ser.key]));
    const n = Math.max(1, shown.length);
    const stripH = (h - bottom - gap * (n + 1)) / n;
    const plotW = w - left - right;
    const tEnd = this.end;
    const tStart = tEnd - this.windowS;
    const src = this.source(tStart, tEnd);
    ctx.font = `${10 * dpr}px system-ui, sans-serif`;
    shown.forEach((strip, k) => {
      const top = gap + k * (stripH + gap);
      const series = strip.series.filter((ser) => this.visible[ser.key]);
      // Range: fixed, or the visible data's own (padded).
      let [ymin, ymax] = strip.range || [Infinity, -Infinity];
      if (!strip.range) {
        for (const ser of series) {
          for (let j = src.first; j < src.last; j++) {
            const lo = src.lo(ser.key, j);
            const hi = src.hi(ser.key, j);
            if (lo < ymin) ymin = lo;
            if (hi > ymax) ymax = hi;
          }
        }
        if (!Number.isFinite(ymin)) { ymin = 0; ymax = 1; }
        const padY = Math.max((ymax - ymin) * 0.1, (strip.minSpan ?? 1) / 2);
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
      const { step, ticks } = niceTicks(ymin, ymax, Math.max(2, Math.round(stripH / (28 * dpr))));
      for (const v of ticks) {
        const y = yOf(v);
        ctx.beginPath(); ctx.moveTo(left, y); ctx.lineTo(left + plotW, y); ctx.stroke();
        ctx.fillText(tickLabel(v, step), left - 5 * dpr, y);
      }
      ctx.textAlign = "left";
      ctx.textBaseline = "top";
      ctx.fillStyle = this.colors.text;
      ctx.fillText(`${strip.title} (${strip.unit})`, left + 6 * dpr, top + 4 * dpr);
      ctx.save();
      ctx.beginPath(); ctx.rect(left, top, plotW, stripH); ctx.clip();
      for (const ser of series) {
        this.drawSeries(src, ser.key, ser.color, tStart, plotW, left, yOf, dpr);
      }
      ctx.restore();
    });
    // Time axis: seconds before the view's end at 1-2-5 steps; the end is "now" when live,
    // else its clock time.
    ctx.fillStyle = this.colors.muted;
    ctx.textBaseline = "bottom";
    const { step, ticks } = niceTicks(0, this.windowS, Math.max(2, Math.round(plotW / (90 * dpr))));
    for (const s of ticks) {
      const x = left + plotW - (s / this.windowS) * plotW;
      ctx.textAlign = s === 0 ? "right" : "center";
      const label = s === 0 ? (this.live ? "now" : clock(tEnd)) : `−${fmtSeconds(s, step)}`;
      ctx.fillText(label, s === 0 ? left + plotW : x, h);
    }
  }

  /** [first, last) sample positions (from the oldest) with tStart <= t <= tEnd. */
  indexRange(tStart, tEnd) {
    const oldest = (this.head - this.count + this.capacity) % this.capacity;
    const search = (t, strict) => {
      let lo = 0;
      let hi = this.count;
      while (lo < hi) {
        const mid = (lo + hi) >> 1;
        const v = this.t[(oldest + mid) % this.capacity];
        if (strict ? v <= t : v < t) lo = mid + 1; else hi = mid;
      }
      return lo;
    };
    return [search(tStart, false), search(tEnd, true)];
  }

  /** Where the view's samples come from: the daemon's full-resolution detail for this view
   *  when it has been fetched (a zoom into the past, where the browser holds only the
   *  decimated history), else the browser's own ring. */
  source(tStart, tEnd) {
    const d = this.detail;
    if (d && d.t.length && d.start <= tStart + 1e-6 && d.end >= tEnd - 1e-6) {
      const first = lowerBound(d.t, tStart);
      const last = lowerBound(d.t, tEnd + 1e-9);
      return { detail: true, first, last, t: (j) => d.t[j],
        lo: (key, j) => d.low[key]?.[j] ?? NaN, hi: (key, j) => d.high[key]?.[j] ?? NaN };
    }
    const [first, last] = this.indexRange(tStart, tEnd);
    const oldest = (this.head - this.count + this.capacity) % this.capacity;
    const at = (j) => (oldest + j) % this.capacity;
    const value = (key, j) => this.data[key][at(j)];
    return { detail: false, first, last, t: (j) => this.t[at(j)], lo: value, hi: value };
  }

  /** Full-resolution samples of one view from the daemon (GET /api/signals with its end and
   *  window), used while the view stays inside them. */
  setDetail(page, keys) {
    if (!page || !Array.isArray(page.t)) { this.detail = null; this.dirty = true; return; }
    const low = {};
    const high = {};
    for (const [key, name] of Object.entries(keys)) {
      const series = page.signals?.[name];
      if (!series) continue;
      low[key] = series.low;
      high[key] = series.high ?? series.low;
    }
    this.detail = { start: page.start_s, end: page.end_s, t: page.t, low, high, samples: page.samples, raw: page.raw };
    this.dirty = true;
  }

  drawSeries(src, key, color, tStart, plotW, left, yOf, dpr) {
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
    for (let j = src.first; j < src.last; j++) {
      const lo = src.lo(key, j);
      const hi = src.hi(key, j);
      if (Number.isNaN(lo)) continue;
      const c = Math.floor(((src.t(j) - tStart) / this.windowS) * plotW);
      if (c !== col) { flush(); col = c; cmin = lo; cmax = hi; } else {
        if (lo < cmin) cmin = lo;
        if (hi > cmax) cmax = hi;
      }
    }
    flush();
    ctx.stroke();
  }
}

function lowerBound(arr, v) {
  let lo = 0;
  let hi = arr.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (arr[mid] < v) lo = mid + 1; else hi = mid;
  }
  return lo;
}

function series0High(page) {
  const first = Object.values(page.signals || {})[0];
  return Boolean(first && first.high);
}

function fmtSeconds(s, step) {
  if (s >= 60 && step >= 30) return `${+(s / 60).toFixed(1)} min`;
  return `${tickLabel(s, step)} s`;
}

function clock(tS) {
  return new Date(tS * 1000).toLocaleTimeString([], { hour: "2-digit", minute: "2-digit", second: "2-digit" });
}
