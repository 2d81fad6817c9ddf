// Trials: the form (with the server's 422 messages per field), live progress with
// ETA, pause/resume/abort, the rows as they come, CSV and archive downloads, operator prompts.
import { get, post, describe, fieldErrors, hasRoute } from "./api.js";
import { $, setText, markUnavailable, showFieldErrors, fmtDuration, num, toast, escapeHtml } from "./ui.js";

const ACTIVE = new Set(["queued", "running", "paused"]);
const MAX_ROWS_SHOWN = 600;

export class TrialsPanel {
  constructor() {
    this.panel = $("#panel-trials");
    this.form = $("#trial-form");
    this.current = null;      // status of the trial shown
    this.rowsOf = null;       // trial id whose rows the table holds
    this.rowCount = 0;
    this.lastRowIndex = -1;   // the newest row in the table: an event's row at or before it is had
    this.pendingRows = null;  // rows of rowsOf that came while its rows were loading
    this.available = true;
    this.pollTimer = null;
    this.form.addEventListener("submit", (e) => { e.preventDefault(); this.start(); });
    this.form.addEventListener("input", () => this.hintRows());
    this.running = null;      // the trial running now (from the status poll), if any
    this.queueKey = "";
    this.queueTimer = null;
    $("#queue-list").addEventListener("click", (e) => {
      const btn = e.target.closest("button[data-act]");
      if (btn) this.queueAction(Number(btn.dataset.id), btn.dataset.act);
    });
    $("#trial-pause").addEventListener("click", () => this.control("pause"));
    $("#trial-resume").addEventListener("click", () => this.control("resume"));
    $("#trial-abort").addEventListener("click", () => this.control("abort"));
    this.hintRows();
  }

  unavailable(text) {
    this.available = false;
    markUnavailable(this.panel, text);
    const note = $("#panel-rows .table-scroll");
    note.insertAdjacentHTML("beforebegin", `<div class="na">${text ? "No trial manager in this daemon." : "Trial rows are not available in this build."}</div>`);
    note.classList.add("hidden");
  }

  async init() {
    if (!(await hasRoute("GET", "/api/trials"))) { this.unavailable(); return; }
    try {
      const list = await get("/api/trials");
      const last = list.reduce((a, t) => (!a || t.id > a.id ? t : a), null);
      if (last) await this.show(last.id);
      await this.refreshQueue();
    } catch (err) {
      if (err.notAvailable) this.unavailable();
      else if (err.status === 503) this.unavailable(`Trials: ${err.message}.`);
    }
  }

  spec() {
    const f = this.form.elements;
    const n = (name) => (f[name].value.trim() === "" ? null : Number(f[name].value));
    return {
      section: n("section"), direction: f.direction.value, max_steps: n("max_steps"),
      increment: n("increment"), settle_s: n("settle_s"), samples_per_step: n("samples_per_step"),
      frames_per_step: n("frames_per_step"), label: f.label.value,
    };
  }

  hintRows() {
    const s = this.spec();
    if (s.max_steps > 0 && s.increment > 0 && s.max_steps % s.increment === 0) {
      const per = 2 * (s.max_steps / s.increment) + 1;
      const rows = per * (s.direction === "both" ? 2 : 1);
      setText("#trial-rows-hint", `${rows} rows`);
    } else setText("#trial-rows-hint", "");
  }

  /** Only what the server cannot say per field (an empty box); the ranges are the server's. */
  validate(s) {
    const e = {};
    for (const k of ["max_steps", "increment", "settle_s", "samples_per_step", "frames_per_step"]) {
      if (s[k] == null || Number.isNaN(s[k])) e[k] = "enter a number";
    }
    return e;
  }

  async start() {
    const spec = this.spec();
    const local = this.validate(spec);
    showFieldErrors(this.form, local);
    if (Object.keys(local).length) return;
    $("#trial-start").disabled = true;
    try {
      const created = await post("/api/trials", spec);
      showFieldErrors(this.form, {});
      const q = created.queue;
      if (q && (q.running != null || (q.position ?? 1) > 1
                || (q.waiting_for && q.waiting_for !== "starting now"))) {
        // It waits: say so, and keep showing the trial that runs.
        const text = `Trial ${created.id} queued (position ${q.position ?? "?"}): it waits ${q.waiting_for}.`;
        this.message(text, "info");
        toast(text);
      } else {
        toast(`trial ${created.id} starting`);
        await this.show(created.id);
      }
      await this.refreshQueue();
    } catch (err) {
      showFieldErrors(this.form, fieldErrors(err));
    } finally {
      $("#trial-start").disabled = false;
    }
  }

  /** The queue: every trial waiting (queued, or held by an e-stop), its spec, why it waits. */
  async refreshQueue() {
    if (!this.available) return;
    // Only the newest request's answer is shown: an older one landing last would put back a
    // queue that has changed (and, were it empty, stop the 2 s re-poll with it).
    const asked = this.queueAsked = (this.queueAsked ?? 0) + 1;
    let list;
    try { list = await get("/api/trials/queue"); } catch { return; }
    if (asked !== this.queueAsked) return;
    this.renderQueue(Array.isArray(list) ? list : []);
  }

  renderQueue(list) {
    const key = JSON.stringify(list.map((q) => [q.id, q.state, q.waiting_for]));
    clearTimeout(this.queueTimer);
    if (list.length) this.queueTimer = setTimeout(() => this.refreshQueue(), 2000);
    if (key === this.queueKey) return;
    this.queueKey = key;
    const held = list.filter((q) => q.held).length;
    setText("#queue-count", list.length ? `${list.length} waiting${held ? ` · ${held} held` : ""}` : "empty");
    $("#queue-list").innerHTML = list.map((q) => {
      const sp = q.spec || {};
      const what = `#${q.id} · section ${q.section} · ${q.direction} · 0–${sp.max_steps} by ${sp.increment} steps · ` +
        `settle ${sp.settle_s} s · ${sp.samples_per_step} samples · ${sp.frames_per_step} frames` +
        `${q.label ? ` · ${escapeHtml(q.label)}` : ""}${q.campaign_id != null ? ` · campaign ${q.campaign_id}` : ""}`;
      const buttons = q.removable
        ? `${q.held ? `<button type="button" data-act="resume" data-id="${q.id}">Resume</button>` : ""}` +
          `<button type="button" data-act="remove" data-id="${q.id}" class="danger-outline">Remove</button>`
        : "";
      return `<li class="${q.held ? "held" : "queued"}" data-trial="${q.id}"><span>${what}</span>` +
        `<span class="why">${escapeHtml(q.waiting_for)}</span>${buttons}</li>`;
    }).join("");
  }

  async queueAction(id, act) {
    try {
      await post(`/api/trials/${id}/${act === "remove" ? "abort" : "resume"}`);
      this.message(`trial ${id}: ${act === "remove" ? "removed from the queue" : "resumed"}`, "ok");
    } catch (err) {
      this.message(`trial ${id} ${act}: ${describe(err)}`, "bad");
    }
    await this.refreshQueue();
  }

  async control(action) {
    if (!this.current) return;
    const id = this.current.id;
    try {
      await post(`/api/trials/${id}/${action}`);
      this.message(`${action}: ok`, "ok");
      await this.refresh();
    } catch (err) {
      this.message(`${action}: ${describe(err)}`, "bad");
    }
  }

  message(text, kind = "") {
    const el = $("#trial-msg");
    el.textContent = text;
    el.className = `msg ${kind}`;
  }

  async show(id) {
    if (this.rowsOf !== id) {
      this.rowsOf = id;
      this.rowCount = 0;
      this.lastRowIndex = -1;
      // Rows committed after the daemon read the list below come as events before its answer
      // does: kept here, they join the table after it (they used to be dropped).
      this.pendingRows = [];
      $("#rows-table tbody").innerHTML = "";
      try {
        const { rows } = await get(`/api/trials/${id}/rows`);
        if (this.rowsOf !== id) return;  // another trial was shown meanwhile
        for (const r of rows.slice(-MAX_ROWS_SHOWN)) this.addRow(r, false);
        this.rowCount = rows.length;
        if (rows.length) this.lastRowIndex = rows[rows.length - 1].index;
      } catch { /* rows come with the events */ }
      if (this.rowsOf !== id) return;
      const pending = this.pendingRows;
      this.pendingRows = null;
      for (const r of pending) this.takeRow(r);
      this.renderCount();
    }
    await this.refresh(id);
  }

  /** A row from the events, once: the list loaded by show() may already hold it. */
  takeRow(r) {
    if (r.index <= this.lastRowIndex) return;
    this.lastRowIndex = r.index;
    this.addRow(r, true);
    this.rowCount++;
    this.renderCount();
  }

  async refresh(id = this.current?.id) {
    if (id == null) return;
    try { this.render(await get(`/api/trials/${id}`)); } catch { /* next poll */ }
  }

  onStatus(trial, queue) {
    if (!this.available) return;
    this.running = trial && (trial.state === "running" || trial.state === "paused") ? trial : null;
    const start = $("#trial-start");
    setText(start, this.running ? "Queue trial" : "Start trial");
    setText("#trial-queue-hint", this.running
      ? `Trial ${this.running.id} is ${this.running.state}: a new trial waits in the queue until it ends.` : "");
    if (trial && trial.id !== this.current?.id) this.show(trial.id);
    else if (trial) this.render(trial);
    const waiting = queue?.waiting ?? 0;
    if (waiting !== this.lastWaiting) { this.lastWaiting = waiting; this.refreshQueue(); }
  }

  onEvent(topic, ev) {
    const id = ev.trial_id;
    if (topic === "trial.prompt") { prompt(ev); return; }
    if (topic === "trial.state") this.queueChanged();
    if (topic === "trial.row" && ev.row && id === this.rowsOf) {
      if (this.pendingRows) this.pendingRows.push(ev.row);
      else this.takeRow(ev.row);
      return;
    }
    if (topic === "trial.state" && ev.state === "running" && id !== this.current?.id) { this.show(id); return; }
    if (id !== this.current?.id) return;
    if (topic === "trial.progress") {
      this.render({ ...this.current, progress: { done: ev.done, total: ev.total }, eta_s: ev.eta_s });
    } else if (topic === "trial.state") {
      this.render({ ...this.current, state: ev.state, reason: ev.reason });
      this.refresh(id);
    }
  }

  /** Any trial's state change may change the queue. */
  queueChanged() {
    clearTimeout(this.queueDebounce);
    this.queueDebounce = setTimeout(() => this.refreshQueue(), 100);
  }

  render(t) {
    if (!t) return;
    this.current = t;
    const p = t.progress || { done: 0, total: 0 };
    const pct = p.total ? (100 * p.done) / p.total : 0;
    setText("#trial-title", `Trial ${t.id} · section ${t.section ?? "?"} · ${t.direction ?? ""}${t.label ? ` · ${t.label}` : ""}`);
    const st = $("#trial-state");
    st.textContent = t.state + (t.pause_requested && t.state === "running" ? " (pausing)" : "");
    st.className = `state ${t.state}`;
    $("#trial-bar").style.width = `${pct.toFixed(1)}%`;
    const eta = ACTIVE.has(t.state) && t.eta_s != null ? ` · ETA ${fmtDuration(t.eta_s)}` : "";
    setText("#trial-progress-text", `${p.done} / ${p.total} rows · ${pct.toFixed(0)}%${eta}`);
    setText("#trial-activity", t.reason ? `${t.state}: ${t.reason}` : t.activity || "");
    $("#trial-pause").disabled = t.state !== "running";
    $("#trial-resume").disabled = !(t.state === "paused" || t.state === "interrupted" || t.pause_requested);
    $("#trial-abort").disabled = !ACTIVE.has(t.state);
    for (const layout of ["paper", "full"]) {
      const a = $(`#trial-csv-${layout}`);
      a.href = `/api/trials/${t.id}/csv?layout=${layout}`;
      a.setAttribute("download", `trial-${t.id}-${layout}.csv`);
      a.classList.toggle("disabled", p.done === 0);
    }
    clearTimeout(this.pollTimer);
    if (ACTIVE.has(t.state)) this.pollTimer = setTimeout(() => this.refresh(), 2000);
  }

  addRow(r, fresh) {
    const body = $("#rows-table tbody");
    const j5 = r.joints_mm && r.joints_mm[4] ? r.joints_mm[4] : null;
    const tr = document.createElement("tr");
    if (fresh) tr.className = "new";
    tr.innerHTML = `<td>${r.index}</td><td>${escapeHtml(r.phase)}</td><td>${r.commanded_steps ?? ""}</td>` +
      `<td>${num(r.E_L)}</td><td>${num(r.E_R)}</td><td>${num(r.R_L, 1)}</td><td>${num(r.R_R, 1)}</td>` +
      `<td>${j5 ? num(j5[0]) : "–"}</td><td>${j5 ? num(j5[1]) : "–"}</td>`;
    body.appendChild(tr);
    while (body.rows.length > MAX_ROWS_SHOWN) body.deleteRow(0);
    const scroller = $("#rows-scroll");
    if (fresh && scroller.scrollHeight - scroller.scrollTop - scroller.clientHeight < 80) scroller.scrollTop = scroller.scrollHeight;
  }

  renderCount() {
    setText("#rows-count", this.rowsOf != null ? `trial ${this.rowsOf} · ${this.rowCount} rows` : "");
  }
}

function prompt(ev) {
  const dialog = $("#prompt-dialog");
  if (ev.resolved) {
    if (dialog.open) dialog.close();
    toast(`section ${ev.section} reached: the trial continues`);
    return;
  }
  setText("#prompt-title", `Slide the sensors to section ${ev.section}`);
  setText("#prompt-text", ev.message || `Slide both RFS to ${num(ev.target_mm)} mm.`);
  setText("#prompt-live", `target ${num(ev.target_mm)} mm ± ${ev.tolerance_mm} mm`);
  if (!dialog.open) dialog.show();  // non-modal: the STOP button stays reachable
}
