// Models: the registry (where each model comes from, what it was trained on, its test error
// with 95 % intervals over trials), one model's Table I, per-joint plot and figures (Fig. 6-8,
// served by the daemon), activate another, and upload an ONNX model with its sidecar.
import { get, post, describe, hasRoute, HttpError, REQUEST_TIMEOUT_MS } from "./api.js";
import { $, setText, markUnavailable, num, toast, escapeHtml } from "./ui.js";

const FIGURES = { fig6: "Fig. 6 — training and validation loss", fig7: "Fig. 7 — scans", fig8: "Fig. 8 — shapes" };
const ORIGIN = { user: "data dir", shipped: "shipped", file: "--model file" };
const UPLOAD_TIMEOUT_MS = 120000;  // a 17 MB model over a slow link, then its checks

/** Per-joint mean, SE and 95 % intervals (mm) and totals from a model's test metrics. */
export function tableOne(model) {
  const m = model.metrics || {};
  const list = (v) => (Array.isArray(v) ? v : null);
  return { mean: list(m.mean_mm), se: list(m.se_mm), ci: list(m.ci95_mm), total: m.total_mean_mm ?? null,
    totalSe: m.total_se_mm ?? null, totalCi: list(m.total_ci95_mm), r2: m.r2 ?? null,
    trials: m.n_trials ?? null, rows: m.n_rows ?? null, method: m.ci_method ?? null };
}

const interval = (ci, d = 3) => (ci && ci.length === 2 ? `[${num(ci[0], d)}, ${num(ci[1], d)}]` : "–");

/** What a model was trained on, in one line: source, trials, rows, and how they were split. */
export function trainedOn(model) {
  const ds = model.dataset;
  if (!ds) return "";
  const parts = [ds.source || ds.kind, ds.trials != null ? `${ds.trials} trials` : null,
    ds.rows != null ? `${ds.rows} rows` : null];
  const sp = ds.split;
  if (sp && sp.train != null) {
    parts.push(`split by ${sp.by || "trial"}: ${sp.train} train / ${sp.validation ?? 0} validation / ${sp.test ?? 0} test`);
  }
  return parts.filter(Boolean).join(" · ");
}

export class ModelsPanel {
  constructor() {
    this.panel = $("#panel-models");
    this.models = [];
    this.shown = null;  // the model whose detail is shown (default: the active one)
    $("#model-upload").addEventListener("submit", (e) => { e.preventDefault(); this.upload(); });
    $("#models-table tbody").addEventListener("click", (e) => {
      const act = e.target.closest("[data-activate]");
      if (act) { this.activate(act.dataset.activate); return; }
      const row = e.target.closest("tr[data-model]");
      if (row) { this.shown = row.dataset.model; this.detail(this.models.find((m) => m.name === this.shown)); this.mark(); }
    });
    // The bars are drawn for the canvas's size at the time: drawn again when it changes (a
    // window widened, the page zoomed), else they stay stretched from the old size.
    this.bars = null;
    new ResizeObserver(() => this.drawBars()).observe($("#model-plot"));
    $("#model-figures").addEventListener("click", (e) => {
      const fig = e.target.closest("[data-figure]");
      if (fig) this.enlarge(fig.dataset.model, fig.dataset.figure);
    });
  }

  async init() { await this.refresh(); }

  async refresh() {
    if (!(await hasRoute("GET", "/api/models"))) { markUnavailable(this.panel); return; }
    let data;
    try {
      data = await get("/api/models");
    } catch (err) {
      if (err.notAvailable) markUnavailable(this.panel);
      else if (err.status === 503) markUnavailable(this.panel, `Models: ${err.message}.`);
      else this.message(describe(err), "bad");
      return;
    }
    this.models = data.models;
    this.active = data.active;
    const body = $("#models-table tbody");
    if (!this.models.length) {
      body.innerHTML = '<tr><td colspan="6" class="muted">no models in the registry</td></tr>';
    } else {
      body.innerHTML = this.models.map((m) => {
        const t = tableOne(m);
        const active = m.name === this.active;
        const from = `${ORIGIN[m.origin] || m.origin || ""}${m.shadows?.length ? " (over shipped)" : ""}`;
        const ds = m.dataset;
        const what = m.ok === false ? `broken: ${m.error}`
          : ds ? [ds.source || ds.kind, ds.trials != null ? `${ds.trials} trials` : null].filter(Boolean).join(" · ") : m.variant || "";
        const button = active ? '<span class="muted">active</span>' : m.ok === false ? ""
          : `<button type="button" data-activate="${escapeHtml(m.name)}" aria-label="Activate model ${escapeHtml(m.name)}">Activate</button>`;
        return `<tr data-model="${escapeHtml(m.name)}" class="${active ? "active" : ""}" title="show ${escapeHtml(m.name)}'s Table I and figures: ${escapeHtml(trainedOn(m))}">` +
          `<td>${escapeHtml(m.name)}</td>` +
          `<td class="small" title="${escapeHtml([m.path, ...(m.shadows || []).map((p) => `used over ${p}`)].join("\n"))}">${escapeHtml(from)}</td>` +
          `<td class="small">${escapeHtml(what)}</td>` +
          `<td class="mono">${num(t.total, 3)} <span class="muted">${interval(t.totalCi)}</span></td><td>${num(t.r2, 4)}</td>` +
          `<td>${button}</td></tr>`;
      }).join("");
    }
    if (!this.models.some((m) => m.name === this.shown)) this.shown = this.active;
    this.detail(this.models.find((m) => m.name === this.shown));
    this.mark();
  }

  mark() {
    for (const tr of $("#models-table tbody").querySelectorAll("tr[data-model]")) {
      tr.classList.toggle("shown", tr.dataset.model === this.shown);
    }
  }

  detail(model) {
    const table = $("#table1");
    const canvas = $("#model-plot");
    const figures = $("#model-figures");
    if (!model) {
      setText("#model-title", "No active model — the shape comes from the camera");
      setText("#model-data", "");
      table.innerHTML = ""; figures.innerHTML = ""; canvas.classList.add("hidden"); this.bars = null; return;
    }
    setText("#model-title", `${model.name === this.active ? "Active model" : "Model"}: ${model.name}` +
      `${model.variant ? ` (${model.variant}${model.width ? `, width ${model.width}` : ""})` : ""}`);
    const ds = model.dataset;
    setText("#model-data", ds ? `Trained on ${trainedOn(model)}${ds.path ? ` — ${ds.path.split("/").pop()}` : ""}` : "No dataset recorded in the sidecar.");
    figures.innerHTML = (model.figures || []).map((f) => {
      const src = `/api/models/${encodeURIComponent(model.name)}/figures/${f}`;
      return `<figure><button type="button" class="figure-thumb" data-model="${escapeHtml(model.name)}" data-figure="${f}" ` +
        `aria-label="enlarge ${escapeHtml(FIGURES[f] || f)}"><img src="${src}" alt="${escapeHtml(model.name)} ${escapeHtml(FIGURES[f] || f)}" loading="lazy"></button>` +
        `<figcaption class="small muted">${escapeHtml(FIGURES[f] || f)}</figcaption></figure>`;
    }).join("") || '<p class="small muted">No figures beside this model.</p>';
    const t = tableOne(model);
    if (!t.mean) { table.innerHTML = '<tr><td class="muted">no per-joint metrics in the sidecar</td></tr>'; canvas.classList.add("hidden"); this.bars = null; return; }
    const ci = t.ci || [];
    const over = t.trials != null ? `${t.trials} test trials never seen in training${t.rows != null ? `, ${t.rows} rows` : ""}` : "held-out test trials";
    // One row a joint (1 proximal .. 5 distal), then the total: it reads down like Table I.
    const rows = t.mean.map((v, i) => `<tr><th>joint ${i + 1}</th><td>${num(v, 3)}</td>` +
      `<td>${interval(ci[i])}</td><td>${num((t.se || [])[i], 3)}</td></tr>`);
    rows.push(`<tr class="total"><th>total</th><td>${num(t.total, 3)}</td><td>${interval(t.totalCi)}</td>` +
      `<td>${num(t.totalSe, 3)}</td></tr>`);
    table.innerHTML = `<caption class="small muted">Table I — joint error (mm) on ${escapeHtml(over)}; ` +
      `95 % intervals ${escapeHtml(t.method ? `(${t.method})` : "over trials")}; R² ${num(t.r2, 5)}</caption>` +
      `<thead><tr><th></th><th>mean mm</th><th>95 % CI mm</th><th>SE mm (rows)</th></tr></thead><tbody>${rows.join("")}</tbody>`;
    canvas.classList.remove("hidden");
    this.bars = { mean: t.mean, ci };
    requestAnimationFrame(() => this.drawBars());
  }

  drawBars() {
    const canvas = $("#model-plot");
    if (this.bars && !canvas.classList.contains("hidden")) drawBars(canvas, this.bars.mean, this.bars.ci);
  }

  enlarge(name, figure) {
    const dialog = $("#figure-dialog");
    setText("#figure-title", `${name}: ${FIGURES[figure] || figure}`);
    const img = $("#figure-img");
    img.src = `/api/models/${encodeURIComponent(name)}/figures/${figure}`;
    img.alt = `${name} ${FIGURES[figure] || figure}`;
    // Non-modal, like every dialog of the page: a modal one made the rest of the page inert,
    // the STOP button with it, for as long as a figure was enlarged.
    if (!dialog.open) dialog.show();
  }

  async activate(name) {
    try {
      await post(`/api/models/${encodeURIComponent(name)}/activate`);
      toast(`model ${name} active`);
      this.message(`${name} activated`, "ok");
      this.shown = name;
    } catch (err) {
      this.message(`activate ${name}: ${describe(err)}`, "bad");
    }
    await this.refresh();
  }

  async upload() {
    const form = $("#model-upload");
    const f = form.elements;
    if (!f.onnx.files.length || !f.sidecar.files.length) {
      this.message("choose the ONNX file and its sidecar (.json)", "bad");
      return;
    }
    const data = new FormData();
    for (const k of ["onnx", "sidecar", "fig6", "fig7", "fig8"]) {
      if (f[k].files.length) data.append(k, f[k].files[0]);
    }
    if (f.name.value.trim()) data.append("name", f.name.value.trim());
    data.append("replace", f.replace.checked ? "true" : "false");
    data.append("activate", f.activate.checked ? "true" : "false");
    $("#model-upload-submit").disabled = true;
    this.message(`uploading ${f.onnx.files[0].name} (${(f.onnx.files[0].size / 1e6).toFixed(1)} MB) and checking it …`);
    try {
      const response = await fetch("/api/models", { method: "POST", body: data, credentials: "same-origin",
        headers: { Accept: "application/json" }, signal: AbortSignal.timeout(Math.max(UPLOAD_TIMEOUT_MS, REQUEST_TIMEOUT_MS)) });
      const body = await response.json().catch(() => null);
      if (!response.ok) throw new HttpError(response.status, body?.detail ?? response.statusText);
      const m = body.model;
      const note = m.shadows?.length ? ` (used over the shipped ${m.name})` : "";
      this.message(`model ${m.name} installed${note}${body.active === m.name ? " and active" : ""}`, "ok");
      toast(`model ${m.name} uploaded`);
      this.shown = m.name;
      form.reset();
      f.activate.checked = true;
    } catch (err) {
      this.message(`upload: ${describe(err)}`, "bad");
    } finally {
      $("#model-upload-submit").disabled = false;
    }
    await this.refresh();
  }

  message(text, kind = "") {
    const el = $("#models-msg");
    el.textContent = text;
    el.className = `msg ${kind}`;
  }
}

/** Bars of each joint's mean error with its 95 % interval as a whisker (mm). */
function drawBars(canvas, mean, ci) {
  const dpr = window.devicePixelRatio || 1;
  const w = (canvas.width = Math.round(canvas.clientWidth * dpr));
  const h = (canvas.height = Math.round(canvas.clientHeight * dpr));
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, w, h);
  const high = (i) => (ci[i] && ci[i].length === 2 ? ci[i][1] : mean[i]);
  const top = Math.max(...mean.map((_, i) => high(i)), 0.1) * 1.15;
  const left = 62 * dpr;
  const bottom = 18 * dpr;
  const bw = (w - left) / mean.length;
  ctx.font = `${10 * dpr}px system-ui, sans-serif`;
  ctx.fillStyle = "#8b98a6";
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  for (const frac of [0, 0.5, 1]) {
    const y = h - bottom - frac * (h - bottom - 6 * dpr);
    ctx.fillText(`${(top * frac).toFixed(2)} mm`, left - 6 * dpr, y);
    ctx.strokeStyle = "rgba(255,255,255,0.08)";
    ctx.beginPath(); ctx.moveTo(left, y); ctx.lineTo(w, y); ctx.stroke();
  }
  const yOf = (v) => h - bottom - (v / top) * (h - bottom - 6 * dpr);
  mean.forEach((m, i) => {
    const x = left + i * bw + bw * 0.25;
    ctx.fillStyle = "#4aa3ff";
    ctx.fillRect(x, yOf(m), bw * 0.5, yOf(0) - yOf(m));
    if (ci[i] && ci[i].length === 2) {
      ctx.strokeStyle = "#dce3ea";
      const cx = x + bw * 0.25;
      ctx.beginPath();
      ctx.moveTo(cx, yOf(ci[i][0])); ctx.lineTo(cx, yOf(ci[i][1]));
      ctx.moveTo(cx - 4 * dpr, yOf(ci[i][0])); ctx.lineTo(cx + 4 * dpr, yOf(ci[i][0]));
      ctx.moveTo(cx - 4 * dpr, yOf(ci[i][1])); ctx.lineTo(cx + 4 * dpr, yOf(ci[i][1]));
      ctx.stroke();
    }
    ctx.fillStyle = "#8b98a6";
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    ctx.fillText(`joint ${i + 1}`, x + bw * 0.25, h - bottom + 4 * dpr);
  });
}
