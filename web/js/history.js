// The history browser: every trial and campaign the store holds, filtered by state, section,
// label and tag; one opened in a dialog with its plot, rows, events, downloads, and its notes
// and tags, editable (PATCH, kept in SQLite).
import { get, api, describe, fieldErrors, hasRoute } from "./api.js";
import { $, setText, escapeHtml, num, fmtDuration, markUnavailable } from "./ui.js";

const PAGE = 200;
const css = (name) => getComputedStyle(document.documentElement).getPropertyValue(name).trim();

function when(t) {
  if (t == null) return "–";
  const d = new Date(t * 1000);
  return `${d.toLocaleDateString()} ${d.toLocaleTimeString([], { hour: "2-digit", minute: "2-digit" })}`;
}

function tagsHtml(tags) {
  return (tags || []).map((t) => `<span class="tag">${escapeHtml(t)}</span>`).join(" ");
}

export class HistoryPanel {
  constructor() {
    this.panel = $("#panel-history");
    this.form = $("#history-filter");
    this.kind = "trials";
    this.open = null;  // { kind, id } shown in the dialog
    this.timer = null;
    this.form.addEventListener("input", () => this.refreshSoon(250));
    this.form.addEventListener("submit", (e) => { e.preventDefault(); this.refresh(); });
    for (const tab of this.panel.querySelectorAll("[data-history-kind]")) {
      tab.addEventListener("click", () => this.setKind(tab.dataset.historyKind));
    }
    $("#history-list").addEventListener("click", (e) => {
      const row = e.target.closest("tr[data-id]");
      if (row) this.show(row.dataset.kind, Number(row.dataset.id));
    });
    $("#history-list").addEventListener("keydown", (e) => {
      const row = e.target.closest("tr[data-id]");
      if (row && (e.key === "Enter" || e.key === " ")) { e.preventDefault(); this.show(row.dataset.kind, Number(row.dataset.id)); }
    });
    $("#hd-trials").addEventListener("click", (e) => {
      const a = e.target.closest("[data-trial]");
      if (a) { e.preventDefault(); this.show("trials", Number(a.dataset.trial)); }
    });
    const annotate = $("#hd-annotate");
    annotate.addEventListener("submit", (e) => { e.preventDefault(); this.save(); });
    // Typed into since the dialog showed it: a refresh must not overwrite it. One listener for
    // the page's life (one added per show piled up on a dialog that stays open and refreshes).
    annotate.addEventListener("input", () => { annotate.dataset.dirty = "1"; });
    // The plot is drawn for the canvas's size: drawn again when the dialog's width changes.
    this.rows = null;
    this.asked = 0;  // list requests made: the newest one's answer is the one shown
    new ResizeObserver(() => { if (this.rows) drawRows($("#hd-plot"), this.rows); }).observe($("#hd-plot"));
  }

  async init() {
    if (!(await hasRoute("GET", "/api/trials"))) { markUnavailable(this.panel); return; }
    await this.refresh();
  }

  setKind(kind) {
    this.kind = kind;
    for (const tab of this.panel.querySelectorAll("[data-history-kind]")) {
      tab.setAttribute("aria-selected", String(tab.dataset.historyKind === kind));
    }
    this.form.elements.section.disabled = kind !== "trials";
    this.refresh();
  }

  refreshSoon(ms = 500) {
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.refresh(), ms);
  }

  query() {
    const f = this.form.elements;
    const q = new URLSearchParams({ order: "newest" });
    if (f.state.value) q.append("state", f.state.value);
    if (this.kind === "trials" && f.section.value) q.set("section", f.section.value);
    if (f.label.value.trim()) q.set("label", f.label.value.trim());
    if (f.tag.value.trim()) q.set("tag", f.tag.value.trim());
    if (this.kind === "trials") q.set("limit", String(PAGE));
    return q;
  }

  async refresh() {
    clearTimeout(this.timer);
    // Refreshes overlap (the page's start, a reconnect, an event, the filter typed into) and
    // their answers can come in any order: only the newest request's answer is shown. An older
    // one (say the unfiltered list asked for at the start) used to land last and stay.
    const asked = ++this.asked;
    let list;
    try {
      list = await get(`/api/${this.kind}?${this.query()}`);
      if (asked !== this.asked) return;
      setText("#history-msg", "");
    } catch (err) {
      if (asked === this.asked) setText("#history-msg", `history: ${describe(err)}`);
      return;
    }
    const body = $("#history-list tbody");
    const head = $("#history-list thead");
    if (this.kind === "trials") {
      head.innerHTML = "<tr><th>#</th><th>created</th><th>label</th><th>section</th><th>direction</th>" +
        "<th>state</th><th>rows</th><th>campaign</th><th>tags</th></tr>";
      body.innerHTML = list.map((t) =>
        `<tr data-kind="trials" data-id="${t.id}" tabindex="0" title="open trial ${t.id}">` +
        `<td>${t.id}</td><td>${when(t.created_at)}</td><td class="text">${escapeHtml(t.label) || '<span class="muted">—</span>'}</td>` +
        `<td>${t.section}</td><td>${escapeHtml(t.direction)}</td>` +
        `<td><span class="state ${escapeHtml(t.state)}">${escapeHtml(t.state)}</span></td>` +
        `<td>${t.progress.done} / ${t.progress.total}</td><td>${t.campaign_id ?? "–"}</td>` +
        `<td class="text">${tagsHtml(t.tags)}</td></tr>`).join("");
    } else {
      head.innerHTML = "<tr><th>#</th><th>created</th><th>label</th><th>state</th><th>trials</th>" +
        "<th>rows</th><th>tags</th></tr>";
      body.innerHTML = list.map((c) =>
        `<tr data-kind="campaigns" data-id="${c.id}" tabindex="0" title="open campaign ${c.id}">` +
        `<td>${c.id}</td><td>${when(c.created_at)}</td><td class="text">${escapeHtml(c.label)}</td>` +
        `<td><span class="state ${escapeHtml(c.state)}">${escapeHtml(c.state)}</span></td>` +
        `<td>${c.progress.trials_done} / ${c.progress.trials_total}</td>` +
        `<td>${c.progress.done} / ${c.progress.total}</td><td class="text">${tagsHtml(c.tags)}</td></tr>`).join("");
    }
    const more = this.kind === "trials" && list.length === PAGE ? ` (the newest ${PAGE}: filter to find older ones)` : "";
    setText("#history-count", `${list.length} ${list.length === 1 ? this.kind.slice(0, -1) : this.kind}${more}`);
  }

  onEvent(topic, ev) {
    // A trial or campaign changed: the list (and an open one) follows, a little later.
    if (!/^(trial|campaign)\.(state|annotated)$/.test(topic)) return;
    this.refreshSoon(600);
    const id = topic.startsWith("trial") ? ev.trial_id : ev.campaign_id;
    const kind = topic.startsWith("trial") ? "trials" : "campaigns";
    if (this.open && this.open.kind === kind && this.open.id === id && !this.editing()) {
      clearTimeout(this.openTimer);
      this.openTimer = setTimeout(() => this.show(kind, id, { keepScroll: true }), 600);
    }
  }

  /** Notes or tags being typed into: a refresh must not overwrite them. */
  editing() {
    const form = $("#hd-annotate");
    return form.contains(document.activeElement) || form.dataset.dirty === "1";
  }

  async show(kind, id, { keepScroll = false } = {}) {
    let item;
    let events = [];
    try {
      [item, events] = await Promise.all([get(`/api/${kind}/${id}`), get(`/api/${kind}/${id}/events`)]);
    } catch (err) {
      setText("#history-msg", `${kind === "trials" ? "trial" : "campaign"} ${id}: ${describe(err)}`);
      return;
    }
    this.open = { kind, id };
    const dialog = $("#history-dialog");
    dialog.dataset.kind = kind;
    dialog.dataset.id = String(id);
    const isTrial = kind === "trials";
    setText("#hd-title", `${isTrial ? "Trial" : "Campaign"} ${id}${item.label ? ` · ${item.label}` : ""}`);
    const st = $("#hd-state");
    st.textContent = item.state;
    st.className = `state ${item.state}`;
    $("#hd-summary").innerHTML = isTrial ? trialSummary(item) : campaignSummary(item);
    $("#hd-downloads").innerHTML = isTrial
      ? ["paper", "full"].map((layout) =>
        `<a class="button-link${item.progress.done ? "" : " disabled"}" download="trial-${id}-${layout}.csv" ` +
        `href="/api/trials/${id}/csv?layout=${layout}">CSV (${layout})</a>`).join(" ")
      : `<a class="button-link${item.progress.done ? "" : " disabled"}" href="/api/campaigns/${id}/archive" ` +
        `download>Archive (.zip)</a>`;
    $("#hd-events").innerHTML = events.map((e) =>
      `<li><span class="mono small muted">${new Date(e.t * 1000).toLocaleString()}</span> ` +
      `<span class="ev-kind">${escapeHtml(e.kind)}</span> ${escapeHtml(e.detail)}</li>`).join("") ||
      '<li class="muted">no events recorded (older than this daemon\'s event log)</li>';
    const form = $("#hd-annotate");
    form.dataset.dirty = "0";
    form.elements.notes.value = item.notes || "";
    form.elements.tags.value = (item.tags || []).join(", ");
    setText("#hd-save-msg", "");
    $("#hd-rows-section").classList.toggle("hidden", !isTrial);
    $("#hd-trials-section").classList.toggle("hidden", isTrial);
    if (!dialog.open) dialog.show();  // non-modal: the STOP button stays reachable
    if (isTrial) await this.showRows(id, keepScroll);  // open first: the plot needs its size
    else {
      $("#hd-trials").innerHTML = (item.trials || []).map((t) =>
        `<li><a href="#" data-trial="${t.id}">trial ${t.id}</a> · section ${t.section} · ${escapeHtml(t.direction)} · ` +
        `<span class="state ${escapeHtml(t.state)}">${escapeHtml(t.state)}</span> · ${t.progress.done} / ${t.progress.total} rows` +
        `${t.reason ? ` <span class="muted small">(${escapeHtml(t.reason)})</span>` : ""}</li>`).join("");
    }
  }

  async showRows(id, keepScroll) {
    let rows = [];
    try { ({ rows } = await get(`/api/trials/${id}/rows?limit=10000`)); } catch { /* none */ }
    const scroller = $("#hd-rows-scroll");
    const top = scroller.scrollTop;
    $("#hd-rows tbody").innerHTML = rows.map((r) => {
      const j5 = r.joints_mm && r.joints_mm[4] ? r.joints_mm[4] : null;
      return `<tr><td>${r.index}</td><td>${escapeHtml(r.phase)}</td><td>${escapeHtml(r.direction)}</td>` +
        `<td>${r.commanded_steps}</td><td>${num(r.E_L)}</td><td>${num(r.E_R)}</td>` +
        `<td>${num(r.R_L, 1)}</td><td>${num(r.R_R, 1)}</td><td>${j5 ? num(j5[0]) : "–"}</td>` +
        `<td>${j5 ? num(j5[1]) : "–"}</td><td class="text small">${escapeHtml((r.flags || []).join(" "))}</td></tr>`;
    }).join("");
    scroller.scrollTop = keepScroll ? top : 0;
    setText("#hd-rows-count", `${rows.length} rows`);
    this.rows = rows;
    drawRows($("#hd-plot"), rows);
  }

  async save() {
    const { id, kind } = this.open || {};
    if (id == null) return;
    const form = $("#hd-annotate");
    const tags = form.elements.tags.value.split(",").map((t) => t.trim()).filter(Boolean);
    const body = { notes: form.elements.notes.value, tags };
    $("#hd-save").disabled = true;
    try {
      const saved = await api("PATCH", `/api/${kind}/${id}`, body);
      form.dataset.dirty = "0";
      form.elements.tags.value = saved.tags.join(", ");
      setText("#hd-save-msg", "saved");
      $("#hd-save-msg").className = "msg ok";
      this.refresh();
    } catch (err) {
      const errors = fieldErrors(err);
      setText("#hd-save-msg", Object.entries(errors).map(([k, v]) => (k === "_form" ? v : `${k}: ${v}`)).join("; "));
      $("#hd-save-msg").className = "msg bad";
    } finally {
      $("#hd-save").disabled = false;
    }
  }
}

function trialSummary(t) {
  const sp = t.spec || {};
  const took = t.started_at && t.ended_at ? ` · took ${fmtDuration(t.ended_at - t.started_at)}` : "";
  return `<dt>section</dt><dd>${t.section} · ${escapeHtml(t.direction)}</dd>` +
    `<dt>steps</dt><dd>0–${sp.max_steps} by ${sp.increment} steps · settle ${sp.settle_s} s · ` +
    `${sp.samples_per_step} samples · ${sp.frames_per_step} frames per step</dd>` +
    `<dt>rows</dt><dd>${t.progress.done} / ${t.progress.total}</dd>` +
    `<dt>when</dt><dd>created ${when(t.created_at)}${t.started_at ? ` · started ${when(t.started_at)}` : ""}${took}</dd>` +
    (t.reason ? `<dt>reason</dt><dd>${escapeHtml(t.reason)}</dd>` : "") +
    (t.campaign_id != null ? `<dt>campaign</dt><dd>${t.campaign_id}</dd>` : "") +
    (t.rig ? `<dt>rig</dt><dd>${escapeHtml(t.rig.name ?? "")} ${escapeHtml(t.rig.fw_version ?? "")}</dd>` : "");
}

function campaignSummary(c) {
  const sp = c.spec || {};
  return `<dt>sections</dt><dd>${escapeHtml((sp.sections || []).join(", "))} × ${sp.repeats ?? "?"} repeats · ${escapeHtml(sp.direction ?? "")}</dd>` +
    `<dt>trials</dt><dd>${c.progress.trials_done} / ${c.progress.trials_total} completed</dd>` +
    `<dt>rows</dt><dd>${c.progress.done} / ${c.progress.total}</dd>` +
    `<dt>when</dt><dd>created ${when(c.created_at)}${c.ended_at ? ` · ended ${when(c.ended_at)}` : ""}</dd>` +
    (c.reason ? `<dt>reason</dt><dd>${escapeHtml(c.reason)}</dd>` : "");
}

/** The trial's rows against its commanded steps: R_L and R_R (ADC, left axis) and the tip's
 *  y5 (mm, right axis) where the camera saw it; bend solid, straighten dashed (hysteresis). */
function drawRows(canvas, rows) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr));
  const h = Math.max(1, Math.round(canvas.clientHeight * dpr));
  canvas.width = w; canvas.height = h;
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, w, h);
  ctx.font = `${11 * dpr}px system-ui, sans-serif`;
  ctx.fillStyle = css("--muted");
  if (!rows.length) { ctx.fillText("no rows yet", 12 * dpr, 20 * dpr); return; }
  const L = 48 * dpr; const R = 48 * dpr; const T = 18 * dpr; const B = 24 * dpr;
  const steps = rows.map((r) => (r.direction === "negative" ? -r.commanded_steps : r.commanded_steps));
  const adc = rows.flatMap((r) => [r.R_L, r.R_R]).filter((v) => v != null);
  const tip = rows.map((r) => (r.joints_mm && r.joints_mm[4] ? r.joints_mm[4][1] : null)).filter((v) => v != null);
  const range = (vals) => {
    let lo = Math.min(...vals); let hi = Math.max(...vals);
    if (!(hi > lo)) { lo -= 1; hi += 1; }
    return [lo, hi];
  };
  const [x0, x1] = range(steps);
  const [a0, a1] = adc.length ? range(adc) : [0, 1];
  const [y0, y1] = tip.length ? range(tip) : [0, 1];
  const X = (v) => L + ((v - x0) / (x1 - x0)) * (w - L - R);
  const YA = (v) => h - B - ((v - a0) / (a1 - a0)) * (h - T - B);
  const YT = (v) => h - B - ((v - y0) / (y1 - y0)) * (h - T - B);
  ctx.strokeStyle = "rgba(255,255,255,0.08)";
  ctx.strokeRect(L, T, w - L - R, h - T - B);
  const series = [
    { get: (r) => r.R_L, y: YA, color: css("--rl") },
    { get: (r) => r.R_R, y: YA, color: css("--rr") },
    { get: (r) => (r.joints_mm && r.joints_mm[4] ? r.joints_mm[4][1] : null), y: YT, color: css("--accent") },
  ];
  for (const s of series) {
    for (const phase of ["bend", "straighten"]) {
      ctx.beginPath();
      ctx.setLineDash(phase === "bend" ? [] : [5 * dpr, 4 * dpr]);
      ctx.strokeStyle = s.color;
      ctx.lineWidth = 1.5 * dpr;
      let started = false;
      rows.forEach((r, i) => {
        const v = s.get(r);
        if (r.phase !== phase || v == null) { started = false; return; }
        if (!started) { ctx.moveTo(X(steps[i]), s.y(v)); started = true; } else ctx.lineTo(X(steps[i]), s.y(v));
      });
      ctx.stroke();
    }
  }
  ctx.setLineDash([]);
  ctx.fillStyle = css("--muted");
  ctx.textAlign = "center";
  ctx.fillText(`commanded steps (${x0} … ${x1}; − is actuator B)`, (L + w - R) / 2, h - 6 * dpr);
  ctx.textAlign = "left";
  ctx.fillText(`R ADC ${a0.toFixed(0)}–${a1.toFixed(0)}`, 4 * dpr, 12 * dpr);
  ctx.textAlign = "right";
  ctx.fillText(tip.length ? `tip y5 mm ${y0.toFixed(1)}–${y1.toFixed(1)}` : "no camera truth", w - 4 * dpr, 12 * dpr);
}
