// The live shape on a canvas: millimetre grid and axes, the estimated curve and joints, the
// camera's truth (a different thing, drawn differently), per-joint error, the tip angle.
// Estimates older than the stream's stale age are drawn hollow and grey with their age and are
// off the curve; the camera's joints are never drawn as estimates. Messages (no model, no
// camera, ...) go in a band below the axis labels, never over the plot. Redrawn on
// requestAnimationFrame when a new frame has arrived (or the canvas was resized).

import { bandPolygon } from "./band.js";
import { redrawWhenDirty } from "./redraw.js";

const VIEW = { xMin: -12, xMax: 114, yMin: -92, yMax: 92 };  // tool frame, mm
const CAPTION_LINE_PX = 16;
const CAPTION_LINES = 2;
const BAND_FILL = "rgba(190,130,255,0.20)";  // the joints' 90 % intervals (band.js)
const BAND_EDGE = "rgba(190,130,255,0.70)";

const css = (name) => getComputedStyle(document.documentElement).getPropertyValue(name).trim();

export class ShapeView {
  /** geometry: GET /api/rig/geometry (the CDM's length and outer diameter, mm). */
  constructor(canvas, geometry) {
    this.canvas = canvas;
    this.lengthMm = geometry.cdm_length_mm;
    this.diameterMm = geometry.cdm_outer_diameter_mm;
    this.ctx = canvas.getContext("2d");
    this.frame = null;
    this.live = false;
    this.dirty = true;
    this.showTruth = true;  // the camera's joints as a reference (the switch, camera_ref.js)
    this.arrivals = [];
    this.lastFrameAt = 0;  // performance.now() of the newest frame
    this.waiting = "waiting for the shape stream …";  // the caption before the first frame
    this.drawn = { joints: [], captions: [], boxes: { axisLabels: [], captions: [], plot: null } };
    this.colors = { accent: css("--accent"), truth: css("--warn"), bad: css("--bad"),
      text: css("--text"), muted: css("--muted"), line: css("--line"), good: css("--good") };
    new ResizeObserver(() => { this.dirty = true; }).observe(canvas);
    redrawWhenDirty(this);
  }

  /** Whether the camera's joints (and the error segments to them) are drawn. */
  setShowTruth(show) {
    if (this.showTruth !== show) { this.showTruth = show; this.dirty = true; }
  }

  /** What the canvas says before the first frame (the rig down: why no frame comes). */
  setWaiting(text) {
    if (this.waiting !== text) { this.waiting = text; this.dirty = true; }
  }

  /** Whether the stream is up; a dead stream greys the last frame out. */
  setLive(live) {
    if (this.live !== live) { this.live = live; this.dirty = true; }
  }

  update(frame) {
    const now = performance.now();
    this.arrivals.push(now);
    this.dropOldArrivals(now);
    this.lastFrameAt = now;
    this.frame = frame;
    this.dirty = true;
  }

  /** Frames per second over the last two seconds (robust to bursty delivery), as of now: a
   *  stream that stopped reads 0 Hz two seconds later, not its last rate for ever. */
  get rateHz() {
    this.dropOldArrivals(performance.now());
    const n = this.arrivals.length;
    const span = n > 1 ? (this.arrivals[n - 1] - this.arrivals[0]) / 1000 : 0;
    return span > 0 ? (n - 1) / span : 0;
  }

  dropOldArrivals(now) {
    let drop = 0;
    while (drop < this.arrivals.length && now - this.arrivals[drop] > 2000) drop++;
    if (drop) this.arrivals.splice(0, drop);
  }

  /** Pixel transform: CDM pointing up the screen (+x up), +y (positive bend) to the left. */
  layout() {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr));
    const h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    const pad = 30 * dpr;
    // Below the plot: the axis labels (~16 px), then the caption band.
    const bottom = pad + CAPTION_LINES * CAPTION_LINE_PX * dpr;
    const spanY = VIEW.yMax - VIEW.yMin;
    const spanX = VIEW.xMax - VIEW.xMin;
    const s = Math.min((w - 2 * pad) / spanY, (h - pad - bottom) / spanX);
    // A canvas too small for the margins (not laid out yet, or squeezed) has no plot: the
    // scale would be negative, and a band circle of negative radius throws.
    if (!(s > 0)) return { w, h, s: 0, dpr, room: false };
    const ox = w / 2 + ((VIEW.yMax + VIEW.yMin) / 2) * s;
    const oy = pad + (h - pad - bottom) / 2 + ((VIEW.xMax + VIEW.xMin) / 2) * s;
    const px = (x, y) => [ox - y * s, oy - x * s];
    const [left, top] = px(VIEW.xMax, VIEW.yMax);
    const [right, floor] = px(VIEW.xMin, VIEW.yMin);
    return { w, h, s, dpr, px, room: true, plot: { left, top, right, bottom: floor } };
  }

  draw() {
    this.dirty = false;
    const L = this.layout();
    const { ctx } = this;
    const c = this.colors;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, L.w, L.h);
    this.drawn = { joints: [], captions: [], band: null, truthDrawn: false, room: L.room,
      boxes: { axisLabels: [], captions: [], plot: L.plot ?? null } };
    if (!L.room) return;  // drawn again when the canvas is resized (the ResizeObserver)
    this.drawGrid(L);
    const f = this.frame;
    // The straight CDM, for reference.
    ctx.lineCap = "round";
    ctx.lineJoin = "round";
    ctx.strokeStyle = "rgba(139,152,166,0.10)";
    ctx.lineWidth = this.diameterMm * L.s;
    this.path(L, [[0, 0], [this.lengthMm, 0]]);
    ctx.stroke();
    // Base block and the blue base marker pair.
    const [bx, by] = L.px(0, 0);
    ctx.fillStyle = "#33414f";
    ctx.fillRect(bx - 16 * L.s, by, 32 * L.s, 8 * L.s);
    ctx.fillStyle = "#4a7dff";
    for (const yy of [-6, 6]) { const [px, py] = L.px(-3, yy); this.dot(px, py, 3.5 * L.dpr); }
    if (!f) { this.captions(L, [this.waiting]); return; }

    const curve = f.curve || [];
    this.drawBand(L, curve, (f.joints || []).filter((j) => !j.stale));
    if (curve.length > 1) {
      ctx.strokeStyle = "rgba(74,163,255,0.16)";
      ctx.lineWidth = this.diameterMm * L.s;
      this.path(L, curve);
      ctx.stroke();
      ctx.strokeStyle = c.accent;
      ctx.lineWidth = 2.5 * L.dpr;
      this.path(L, curve);
      ctx.stroke();
    }
    const truth = this.showTruth ? f.truth : null;
    if (truth && truth.length) {
      this.drawn.truthDrawn = true;
      ctx.setLineDash([6 * L.dpr, 5 * L.dpr]);
      ctx.strokeStyle = c.truth;
      ctx.lineWidth = 1.5 * L.dpr;
      this.path(L, [[0, 0], ...truth]);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    // Error segments from each current estimate to its truth (a stale one has no error).
    const joints = f.joints || [];
    const fresh = joints.filter((j) => !j.stale);
    const stale = joints.filter((j) => j.stale);
    if (truth) {
      ctx.strokeStyle = c.bad;
      ctx.lineWidth = 1.5 * L.dpr;
      for (const j of fresh) {
        const t = truth[j.n - 1];
        if (!t) continue;
        this.path(L, [[j.x, j.y], t]);
        ctx.stroke();
      }
      for (const t of truth) {
        const [px, py] = L.px(t[0], t[1]);
        ctx.beginPath();
        ctx.arc(px, py, 11 * L.dpr, 0, 2 * Math.PI);
        ctx.strokeStyle = c.truth;
        ctx.lineWidth = 1.5 * L.dpr;
        ctx.stroke();
      }
    }
    ctx.font = `600 ${11 * L.dpr}px system-ui, sans-serif`;
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    // Stale estimates: a hollow grey ring with the joint number and the estimate's age.
    for (const j of stale) {
      const [px, py] = L.px(j.x, j.y);
      ctx.setLineDash([3 * L.dpr, 3 * L.dpr]);
      ctx.strokeStyle = c.muted;
      ctx.lineWidth = 1.5 * L.dpr;
      ctx.beginPath();
      ctx.arc(px, py, 8 * L.dpr, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.setLineDash([]);
      ctx.fillStyle = c.muted;
      ctx.fillText(String(j.n), px, py + 0.5);
      ctx.font = `${10 * L.dpr}px system-ui, sans-serif`;
      ctx.fillText(ageText(j.age_ms), px, py + 16 * L.dpr);
      ctx.font = `600 ${11 * L.dpr}px system-ui, sans-serif`;
      this.drawn.joints.push({ n: j.n, style: "stale", x: px, y: py });
    }
    for (const j of fresh) {
      const [px, py] = L.px(j.x, j.y);
      ctx.fillStyle = c.accent;
      this.dot(px, py, 8 * L.dpr);
      ctx.fillStyle = "#0b1015";
      ctx.fillText(String(j.n), px, py + 0.5);
      this.drawn.joints.push({ n: j.n, style: "estimate", x: px, y: py });
    }
    if (f.section && f.model_state === "answering") {
      const j = fresh.find((q) => q.n === f.section);
      if (j) {
        const [px, py] = L.px(j.x, j.y);
        ctx.beginPath();
        ctx.arc(px, py, 14 * L.dpr, 0, 2 * Math.PI);
        ctx.strokeStyle = c.good;
        ctx.lineWidth = 1.5 * L.dpr;
        ctx.stroke();
      }
    }
    if (curve.length > 1) this.drawTip(L, curve[curve.length - 1], f.tip_deg);
    this.drawLegend(L, f, stale.length > 0, truth);
    if (!this.live) {
      ctx.fillStyle = "rgba(11,16,21,0.6)";
      ctx.fillRect(0, 0, L.w, L.h);
      this.captions(L, ["stream down: showing the last frame received; reconnecting …"]);
      return;
    }
    this.captions(L, frameMessages(f, fresh.length, stale.length));
  }

  drawGrid(L) {
    const { ctx } = this;
    const c = this.colors;
    ctx.lineWidth = 1;
    for (let x = Math.ceil(VIEW.xMin / 5) * 5; x <= VIEW.xMax; x += 5) {
      ctx.strokeStyle = x % 10 ? "rgba(255,255,255,0.035)" : "rgba(255,255,255,0.08)";
      this.path(L, [[x, VIEW.yMin], [x, VIEW.yMax]]);
      ctx.stroke();
    }
    for (let y = Math.ceil(VIEW.yMin / 5) * 5; y <= VIEW.yMax; y += 5) {
      ctx.strokeStyle = y % 10 ? "rgba(255,255,255,0.035)" : "rgba(255,255,255,0.08)";
      this.path(L, [[VIEW.xMin, y], [VIEW.xMax, y]]);
      ctx.stroke();
    }
    // Axes through the base.
    ctx.strokeStyle = "rgba(220,227,234,0.45)";
    ctx.lineWidth = 1.2 * L.dpr;
    this.path(L, [[VIEW.xMin, 0], [VIEW.xMax, 0]]);
    ctx.stroke();
    this.path(L, [[0, VIEW.yMin], [0, VIEW.yMax]]);
    ctx.stroke();
    ctx.fillStyle = c.muted;
    ctx.font = `${10 * L.dpr}px ${getComputedStyle(document.body).fontFamily}`;
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    const labelH = 10 * L.dpr;
    for (let y = -80; y <= 80; y += 20) {
      const [px, py] = L.px(VIEW.xMin, y);
      ctx.fillText(String(y), px, py + 3 * L.dpr);
      const w = ctx.measureText(String(y)).width;
      this.drawn.boxes.axisLabels.push({ left: px - w / 2, right: px + w / 2, top: py + 3 * L.dpr, bottom: py + 3 * L.dpr + labelH });
    }
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (let x = 0; x <= 110; x += 20) {
      const [px, py] = L.px(x, VIEW.yMin);
      ctx.fillText(String(x), px - 4 * L.dpr, py);
      const w = ctx.measureText(String(x)).width;
      this.drawn.boxes.axisLabels.push({ left: px - 4 * L.dpr - w, right: px - 4 * L.dpr, top: py - labelH / 2, bottom: py + labelH / 2 });
    }
    ctx.fillStyle = c.text;
    ctx.textAlign = "left";
    const [ax, ay] = L.px(VIEW.xMax - 2, 1.5);
    ctx.fillText("x mm", ax + 4 * L.dpr, ay + 4 * L.dpr);
    const [yx, yy] = L.px(2.5, VIEW.yMax - 2);
    ctx.fillText("← +y mm", yx, yy);
  }

  drawTip(L, tip, deg) {
    const { ctx } = this;
    const [px, py] = L.px(tip[0], tip[1]);
    const rad = (deg * Math.PI) / 180;
    const len = 16 * L.s;
    const ex = px - Math.sin(rad) * len;
    const ey = py - Math.cos(rad) * len;
    ctx.strokeStyle = this.colors.text;
    ctx.lineWidth = 1.5 * L.dpr;
    ctx.beginPath();
    ctx.moveTo(px, py);
    ctx.lineTo(ex, ey);
    ctx.stroke();
    const head = 6 * L.dpr;
    const a = Math.atan2(ey - py, ex - px);
    ctx.beginPath();
    ctx.moveTo(ex, ey);
    ctx.lineTo(ex - head * Math.cos(a - 0.4), ey - head * Math.sin(a - 0.4));
    ctx.lineTo(ex - head * Math.cos(a + 0.4), ey - head * Math.sin(a + 0.4));
    ctx.closePath();
    ctx.fillStyle = this.colors.text;
    ctx.fill();
    ctx.font = `600 ${13 * L.dpr}px system-ui, sans-serif`;
    ctx.textAlign = deg >= 0 ? "right" : "left";
    ctx.textBaseline = "bottom";
    ctx.fillText(`${deg >= 0 ? "+" : ""}${deg.toFixed(1)}°`, ex + (deg >= 0 ? -6 : 6) * L.dpr, ey);
  }

  /** The joints' 90 % radii as a shaded band along the curve, and a thin circle of that
   *  radius round each joint; `drawn.band` records its extent (px) for tests. */
  drawBand(L, curve, fresh) {
    const band = bandPolygon(curve, fresh);
    if (!band) return;
    const { ctx } = this;
    // Violet, not the estimate's blue: the band must not read as the CDM's body drawn round it.
    ctx.fillStyle = BAND_FILL;
    this.path(L, band.outline);
    ctx.closePath();
    ctx.fill();
    ctx.strokeStyle = BAND_EDGE;
    ctx.lineWidth = 1 * L.dpr;
    ctx.stroke();
    const px = band.outline.map((p) => L.px(p[0], p[1]));
    const xs = px.map((p) => p[0]);
    const ys = px.map((p) => p[1]);
    const circles = [];
    ctx.strokeStyle = BAND_EDGE;
    ctx.lineWidth = 1 * L.dpr;
    ctx.setLineDash([2 * L.dpr, 3 * L.dpr]);
    for (const j of fresh) {
      if (!Number.isFinite(j.r90_mm)) continue;
      const [cx, cy] = L.px(j.x, j.y);
      ctx.beginPath();
      ctx.arc(cx, cy, j.r90_mm * L.s, 0, 2 * Math.PI);
      ctx.stroke();
      circles.push({ n: j.n, r90_mm: j.r90_mm, radius_px: j.r90_mm * L.s });
    }
    ctx.setLineDash([]);
    this.drawn.band = { points: band.outline.length, max_half_width_mm: Math.max(...band.halfWidths),
      px_per_mm: L.s, box: { left: Math.min(...xs), right: Math.max(...xs), top: Math.min(...ys), bottom: Math.max(...ys) },
      circles };
  }

  drawLegend(L, f, anyStale, truth = f.truth) {
    const { ctx } = this;
    const c = this.colors;
    const d = L.dpr;
    let y = 14 * d;
    const x = 12 * d;
    ctx.font = `${11 * d}px system-ui, sans-serif`;
    ctx.textAlign = "left";
    ctx.textBaseline = "middle";
    const item = (color, dashed, label) => {
      ctx.strokeStyle = color;
      ctx.lineWidth = 2 * d;
      ctx.setLineDash(dashed ? [5 * d, 4 * d] : []);
      ctx.beginPath();
      ctx.moveTo(x, y);
      ctx.lineTo(x + 20 * d, y);
      ctx.stroke();
      ctx.setLineDash([]);
      ctx.fillStyle = c.text;
      ctx.fillText(label, x + 26 * d, y);
      y += 16 * d;
    };
    item(c.accent, false, f.scan ? "estimate (scan fusion)" : "estimate (model)");
    if (this.drawn.band) {
      ctx.fillStyle = BAND_FILL;
      ctx.fillRect(x, y - 5 * d, 20 * d, 10 * d);
      ctx.strokeStyle = BAND_EDGE;
      ctx.lineWidth = 1 * d;
      ctx.strokeRect(x, y - 5 * d, 20 * d, 10 * d);
      ctx.fillStyle = c.text;
      ctx.fillText("90 % interval (r90)", x + 26 * d, y);
      y += 16 * d;
    }
    if (truth) item(c.truth, true, "camera (truth)");
    if (truth) item(c.bad, false, "error");
    if (anyStale) item(c.muted, true, `stale estimate (> ${((f.stale_after_ms ?? 2000) / 1000).toFixed(1)} s, off the curve)`);
    ctx.textAlign = "right";
    ctx.fillStyle = c.muted;
    const r = L.w - 12 * d;
    ctx.fillText(`seq ${f.seq}`, r, 14 * d);
    ctx.fillText(`${this.rateHz.toFixed(0)} Hz`, r, 30 * d);
    ctx.fillText(`build ${(f.latency_us?.total ?? 0).toFixed(0)} µs`, r, 46 * d);
  }

  /** Up to two lines in the band under the axis labels (never over the plot or its labels). */
  captions(L, lines) {
    const { ctx } = this;
    ctx.fillStyle = this.colors.muted;
    ctx.font = `${12 * L.dpr}px system-ui, sans-serif`;
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    const shown = lines.slice(0, CAPTION_LINES);
    const line = CAPTION_LINE_PX * L.dpr;
    const room = L.w - 8 * L.dpr;
    shown.forEach((text, i) => {
      const y = L.h - (shown.length - i - 0.5) * line - 4 * L.dpr;
      // A narrow canvas (a phone, a squeezed window) gets the whole sentence smaller, not cut
      // off at both ends.
      let w = ctx.measureText(text).width;
      const font = ctx.font;
      if (w > room && room > 0) {
        ctx.font = `${(12 * L.dpr * room) / w}px system-ui, sans-serif`;
        w = ctx.measureText(text).width;
      }
      ctx.fillText(text, L.w / 2, y);
      ctx.font = font;
      this.drawn.boxes.captions.push({ left: L.w / 2 - w / 2, right: L.w / 2 + w / 2, top: y - line / 2 + 2 * L.dpr, bottom: y + line / 2 - 2 * L.dpr });
    });
    this.drawn.captions = shown;
  }

  path(L, pts) {
    const { ctx } = this;
    ctx.beginPath();
    pts.forEach((p, i) => {
      const [px, py] = L.px(p[0], p[1]);
      if (i) ctx.lineTo(px, py); else ctx.moveTo(px, py);
    });
  }

  dot(x, y, r) {
    const { ctx } = this;
    ctx.beginPath();
    ctx.arc(x, y, r, 0, 2 * Math.PI);
    ctx.fill();
  }
}

function ageText(ms) { return ms < 1000 ? `${ms.toFixed(0)} ms` : ms < 60000 ? `${(ms / 1000).toFixed(1)} s` : `${(ms / 60000).toFixed(1)} min`; }

/** What the canvas must say about this frame, most important first (at most two lines). */
export function frameMessages(f, freshCount, staleCount) {
  const out = [];
  const staleS = ((f.stale_after_ms ?? 2000) / 1000).toFixed(1);
  if (!freshCount) {
    if (f.model_state === "none") out.push("no estimate: this daemon has no estimator");
    else if (f.model_state === "unavailable") out.push("no estimate: the model is not answering (is a model loaded? see the Models panel)");
    else if (f.at_section === false) out.push(`no estimate: the sensors are not at a section (the model answers only there)${staleCount ? `; older ones greyed (> ${staleS} s)` : ""}`);
    else out.push(staleCount ? `no current estimate: ${staleCount} older than ${staleS} s, greyed and off the curve` : "no estimate yet");
  } else if (staleCount) {
    out.push(`${staleCount} estimate${staleCount > 1 ? "s" : ""} older than ${staleS} s: greyed, off the curve`);
  }
  if (f.camera === "none") out.push("no camera: no ground truth, no error figures");
  else if (f.camera === "stale") out.push("camera: no recent frame, no ground truth now");
  return out;
}
