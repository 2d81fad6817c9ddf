// CDMSense dashboard: boot and wiring. Plain ES modules, no build step, nothing fetched from
// outside this daemon.
import { LiveSocket, get, post, describe, onReachability } from "./js/api.js";
import { ShapeView } from "./js/shapeview.js";
import { StripChart } from "./js/plotter.js";
import { TrialsPanel } from "./js/trials.js";
import { CampaignPanel } from "./js/campaign.js";
import { CameraPanel } from "./js/lab.js";
import { ModelsPanel } from "./js/models.js";
import { SignalsPanel } from "./js/signals.js";
import { HistoryPanel } from "./js/history.js";
import { $, setBadge, setText, toast, escapeHtml } from "./js/ui.js";
import { ReplayBar } from "./js/replay.js";
import { JogTargets, RackControls } from "./js/rigcontrols.js";
import { CameraEnlarge } from "./js/camera_view.js";
import { CameraReference } from "./js/camera_ref.js";

/** The rig's dimensions, from the daemon (cdmsense.geometry is their one home). */
async function loadGeometry() {
  for (;;) {
    try { return await get("/api/rig/geometry"); } catch { /* the daemon is restarting */ }
    await new Promise((resolve) => setTimeout(resolve, 1000));
  }
}
const GEOMETRY = await loadGeometry();
const MAX_STEPS = GEOMETRY.max_steps;
const state = { status: null, lastSample: null, authorised: true, reachable: true };

// --- live shape and traces ---------------------------------------------------------------
const shapeView = new ShapeView($("#shape-canvas"), GEOMETRY);
const cameraRef = new CameraReference((shown) => shapeView.setShowTruth(shown));
const color = (n) => getComputedStyle(document.documentElement).getPropertyValue(n).trim();
const chart = new StripChart($("#trace-canvas"), [
  { title: "RFS", unit: "ADC", minSpan: 4, series: [{ key: "rl", color: color("--rl") }, { key: "rr", color: color("--rr") }] },
  { title: "insertion", unit: "mm", minSpan: 1, series: [{ key: "el", color: color("--el") }, { key: "er", color: color("--er") }] },
  { title: "actuators", unit: "steps", range: [-40, MAX_STEPS + 40], series: [{ key: "ma", color: color("--ma") }, { key: "mb", color: color("--mb") }] },
]);
const signals = new SignalsPanel(chart);

let frames = 0;
let streamOpen = false;
const stream = { state: "connecting", openedAt: 0, retryAt: 0 };
let eventSocket = null;
const shapeSocket = new LiveSocket("/ws/shape", {
  onMessage(frame) {
    if (frame.type !== "shape") return;
    frames++;
    cameraRef.onFrame(frame);
    shapeView.update(frame);
    const s = frame.sample;
    if (s) {
      state.lastSample = s;
      signals.push(frame.t, s);
    }
  },
  onState(st, info) {
    streamOpen = st === "open";
    stream.state = st;
    if (st === "open") stream.openedAt = performance.now();
    if (st === "closed") stream.retryAt = info.retryAt;
    shapeView.setLive(streamOpen);
    renderStreamBadge(performance.now());
  },
}).start();

// A socket can be open and dead: a laptop that slept, a NAT entry dropped, a daemon frozen;
// no close ever arrives. It is stalled when no frame came for STALL_MS while the daemon's
// status shows newer frames than the last one here (or the daemon does not answer at all):
// then both sockets connect again, and the badge and the greyed shape say so meanwhile.
const STALL_MS = 3000;
function streamStalled(now) {
  if (!streamOpen) return false;
  const since = Math.max(shapeView.lastFrameAt, stream.openedAt);
  if (now - since < STALL_MS) return false;
  if (!state.reachable) return true;
  const latest = state.status?.shape?.latest_seq;
  return state.statusAt > since + 1000 && latest != null && latest !== shapeView.frame?.seq;
}

/** The stream badge: its rate; a quiet open stream says since when; a retry counts down. */
function renderStreamBadge(now) {
  if (stream.state === "open") {
    const quietMs = now - Math.max(shapeView.lastFrameAt, stream.openedAt);
    const rate = shapeView.rateHz;
    if (quietMs > 2000) setBadge("#badge-stream", "warn", `stream open · no frame for ${(quietMs / 1000).toFixed(0)} s`);
    else setBadge("#badge-stream", "ok", rate > 0 ? `stream ${rate.toFixed(0)} Hz` : "stream live");
  } else if (stream.state === "connecting") {
    setBadge("#badge-stream", "warn", "stream connecting");
  } else {
    setBadge("#badge-stream", "bad", `stream down · retry in ${Math.max(0, (stream.retryAt - now) / 1000).toFixed(1)} s`);
  }
}

// Joint table and readouts: a few times a second is plenty for text. The estimate and the
// camera are different things and have their own columns; a joint without a current estimate
// says so (and how old its last one is), and gets no error figure.
setInterval(() => {
  const now = performance.now();
  if (streamStalled(now)) {
    const quietS = ((now - Math.max(shapeView.lastFrameAt, stream.openedAt)) / 1000).toFixed(0);
    shapeSocket.reconnect(`no frame for ${quietS} s`);
    eventSocket?.reconnect("the shape stream stalled");
  }
  renderStreamBadge(now);
  const f = shapeView.frame;
  if (!f) return;
  const infer = f.model_state === "answering" ? `infer ${f.latency_us.infer.toFixed(0)} µs` : `model ${f.model_state ?? "–"}`;
  setText("#shape-readout", `tip ${f.tip_deg >= 0 ? "+" : ""}${f.tip_deg.toFixed(1)}° · section ${f.section ?? "–"}${f.at_section === false ? " (not at it)" : ""} · ${infer}`);
  const body = $("#joint-table tbody");
  const rows = [];
  for (let n = 1; n <= 5; n++) {
    const j = (f.joints || []).find((q) => q.n === n);
    const t = f.truth ? f.truth[n - 1] : null;
    const fresh = j && !j.stale;
    const err = fresh && t ? Math.hypot(j.x - t[0], j.y - t[1]).toFixed(2) : "–";
    const cls = !j ? "missing" : j.stale ? "stale" : "fresh";
    const when = !j ? "no estimate" : j.stale ? `stale · ${age(j.age_ms)}` : age(j.age_ms);
    rows.push(`<tr class="${cls}" data-joint="${n}"><td>${n}</td>` +
      `<td class="est">${j ? j.x.toFixed(2) : "–"}</td><td class="est">${j ? j.y.toFixed(2) : "–"}</td>` +
      `<td class="est r90">${j && Number.isFinite(j.r90_mm) ? `± ${j.r90_mm.toFixed(2)}` : "–"}</td>` +
      `<td class="cam">${t ? t[0].toFixed(2) : "–"}</td><td class="cam">${t ? t[1].toFixed(2) : "–"}</td>` +
      `<td class="err">${err}</td><td class="age">${when}</td></tr>`);
  }
  body.innerHTML = rows.join("");
  if (f.sample) signals.readout(f.sample, f.seq);
}, 200);

function age(ms) { return ms < 1000 ? `${ms.toFixed(0)} ms` : `${(ms / 1000).toFixed(1)} s`; }

// --- reachability and the status poll ----------------------------------------------------
onReachability((ok) => {
  state.reachable = ok;
  if (ok) setBadge("#badge-daemon", "ok", "daemon");
  else setBadge("#badge-daemon", "bad", "daemon unreachable");
  updateBanner();
});

function updateBanner() {
  const banner = $("#banner");
  if (!state.reachable) {
    banner.className = "banner";
    banner.textContent = "The daemon is unreachable. Retrying by itself — check that `cdmsense serve` (or `make run`) is running.";
  } else if (!state.authorised) {
    banner.className = "banner info";
    banner.textContent = "Read-only: this browser has no access token. Open the dashboard URL the daemon printed (http://127.0.0.1:…/?token=…) to control the rig.";
  } else {
    banner.className = "banner hidden";
  }
}

async function pollStatus() {
  try {
    const st = await get("/api/status");
    state.status = st;
    state.statusAt = performance.now();
    renderStatus(st);
  } catch { /* reachability handler shows it */ }
  setTimeout(pollStatus, state.reachable ? 1000 : 2000);
}

function renderStatus(st) {
  setText("#version", st.version ? `v${st.version}` : "");
  const rig = st.rig || {};
  if (rig.connected) setBadge("#badge-rig", "ok", "rig connected");
  else setBadge("#badge-rig", "bad", "rig disconnected");
  const why = rig.handshake?.message || rig.last_error;
  setText("#rig-link", rig.connected ? `connected${rig.connected_since ? ` since ${new Date(rig.connected_since * 1000).toLocaleTimeString()}` : ""}` : `down${why ? ` — ${why}` : ""}`);
  $("#rig-link").className = rig.connected ? "ok-text" : "bad-text";
  // Frames come from rig samples: with the rig down the stream is up and silent, say why.
  shapeView.setWaiting(rig.connected ? "waiting for the shape stream …"
    : "no frames: the rig is not connected (see the Rig panel)");
  const h = rig.hello;
  setText("#rig-fw", h ? `${h.name} ${h.fw_version} · protocol ${h.protocol}${h.caps?.length ? ` · ${h.caps.join("+")}` : ""}` : "—");
  setText("#rig-port", rig.port || "—");
  const s = rig.latest_sample;
  if (s) {
    setText("#pos-A", String(s.ma_steps));
    setText("#pos-B", String(s.mb_steps));
    const flags = [s.moving && "moving", s.estopped && "E-STOPPED", s.watchdog_tripped && "watchdog"].filter(Boolean);
    setText("#rig-flags", flags.length ? flags.join(", ") : "idle");
    $("#rig-flags").className = s.estopped || s.watchdog_tripped ? "bad-text" : "";
  }
  const counters = rig.counters || {};
  $("#rig-counters").innerHTML = Object.entries(counters)
    .map(([k, v]) => `<dt>${escapeHtml(k.replaceAll("_", " "))}</dt><dd class="mono">${escapeHtml(v)}</dd>`).join("");
  renderModelBadge(st.model, st.shape);
  renderEstop(st.estop);
  const cam = st.camera;
  // Without a camera its panel is only clutter: hidden (the badge says "camera off").
  $("#panel-camera").classList.toggle("hidden", cam == null);
  if (cam) setBadge("#badge-camera", (cam.connected ?? cam.running) === false ? "warn" : "ok", `camera${cam.fps ? ` ${Number(cam.fps).toFixed(0)} fps` : cam.state ? ` ${cam.state}` : ""}`);
  else setBadge("#badge-camera", "", "camera off");
  racks.onStatus(rig);
  trials.onStatus(st.trial, st.queue);
  camera.onStatus(st.camera ?? null);
}

/** The model badge says what the estimator is doing: idle when it makes no calls, amber when
 *  its recent p99 is over the budget, red when over twice the budget, with the figures. */
function renderModelBadge(model, shape) {
  const name = model?.active;
  const el = $("#badge-model");
  if (!name) { setBadge("#badge-model", "warn", "no model"); el.title = "no model is active"; return; }
  const state = shape?.model_state;
  const p99 = model.p99_us;
  const budget = model.budget_us;
  if (state === "unavailable") {
    setBadge("#badge-model", "bad", `model ${name}: not answering`);
    el.title = shape?.model_error || "the estimator raised";
  } else if (state !== "answering") {
    const ago = shape?.last_infer_age_s;
    setBadge("#badge-model", "idle", `model ${name} idle`);
    el.title = `no estimate asked${ago != null ? ` for ${ago.toFixed(0)} s` : " yet"}: the model answers only with the sensors at a section`;
  } else if (p99 != null && budget && p99 > budget) {
    // The CPU time tells a slow model from calls that waited for a core (a busy machine).
    const cpu = model.cpu_p99_us;
    const waited = cpu != null && cpu <= budget;
    const text = `model ${name} · p99 ${p99.toFixed(0)} µs > ${budget.toFixed(0)} µs budget` +
      (cpu != null ? ` · CPU p99 ${cpu.toFixed(0)} µs` : "");
    setBadge("#badge-model", p99 > 2 * budget && !waited ? "bad" : "warn", text);
    el.title = waited
      ? "the recent 99th-percentile time per estimate is over the budget, but the estimates' own CPU time is within it: the slow calls waited for a core (other work on this machine: the twin, the camera, a browser)"
      : "the recent 99th-percentile inference time is over the budget";
  } else {
    setBadge("#badge-model", "ok", `model ${name}${p99 != null ? ` · p99 ${p99.toFixed(0)} µs` : ""}`);
    el.title = budget ? `within the ${budget.toFixed(0)} µs budget` : "";
  }
}

// --- the e-stop latch: a banner while latched, motion controls off, the reset ------------
const MOTION_CONTROLS = ".act button, .act input, #btn-home, #btn-zero, #rack-controls button, #rack-controls input";
function renderEstop(estop) {
  if (!estop) return;
  state.estop = estop;
  const latched = estop.state === "estopped";
  $("#estop-banner").classList.toggle("hidden", !latched);
  document.body.classList.toggle("estopped", latched);
  if (latched) {
    jogTargets.clear();  // the e-stop stopped the actuators short of their targets
    const at = estop.at ? new Date(estop.at * 1000).toLocaleTimeString() : "?";
    const who = [estop.source, estop.by && `from ${estop.by}`, estop.via && `(${estop.via})`].filter(Boolean).join(" ");
    setText("#estop-text", `since ${at}, by ${who}: ${estop.detail ?? ""}.`);
  }
  for (const el of document.querySelectorAll(MOTION_CONTROLS)) {
    el.disabled = latched;
    el.dataset.title ??= el.title;  // the control's own tooltip, back after a reset
    el.title = latched ? "e-stop latched: reset it first" : el.dataset.title;
  }
  setText("#rig-hint", latched ? "E-stop latched: motion commands are refused until the reset." : "Targets are bounded to 0 … 1440 steps.");
}

$("#estop-reset").addEventListener("click", async () => {
  try {
    const answer = await post("/api/rig/reset");
    renderEstop(answer.estop);
    setText("#estop-reset-msg", "");
    toast("e-stop reset: nothing moved; resume held trials to run them");
  } catch (err) {
    setText("#estop-reset-msg", err.status === 401 || err.status === 403
      ? "the reset needs the access token: open the dashboard URL the daemon printed" : describe(err));
  }
});

// --- rig control ------------------------------------------------------------------------
function rigMessage(text, kind = "") {
  const el = $("#rig-msg");
  el.textContent = text;
  el.className = `msg ${kind}`;
}

async function command(path, body, what) {
  try {
    await post(path, body);
    state.authorised = true;
    updateBanner();
    rigMessage(`${what}: ok`, "ok");
    return true;
  } catch (err) {
    if (err.status === 401 || err.status === 403) { state.authorised = false; updateBanner(); }
    rigMessage(`${what}: ${describe(err)}`, "bad");
    return false;
  }
}

function currentSteps(actuator) {
  const s = state.lastSample;
  if (s) return actuator === "A" ? s.ma : s.mb;
  const l = state.status?.rig?.latest_sample;
  return l ? (actuator === "A" ? l.ma_steps : l.mb_steps) : 0;
}

const jogTargets = new JogTargets();
const racks = new RackControls(GEOMETRY, rigMessage);

function rigMoving() {
  const f = state.lastSample?.flags;
  if (f != null) return Boolean(f & 1);
  return Boolean(state.status?.rig?.latest_sample?.moving);
}

async function move(actuator, target) {
  if (!Number.isInteger(target) || target < 0 || target > MAX_STEPS) {
    rigMessage(`target must be a whole number of steps in 0 … ${MAX_STEPS}`, "bad");
    return false;
  }
  $(`#target-${actuator}`).value = String(target);
  jogTargets.set(actuator, target);
  const ok = await command("/api/rig/move", { actuator, target }, `move ${actuator} → ${target} steps`);
  if (!ok) jogTargets.refused(actuator, target);
  return ok;
}

for (const act of document.querySelectorAll(".act")) {
  const actuator = act.dataset.actuator;
  for (const btn of act.querySelectorAll("[data-jog]")) {
    btn.addEventListener("click", () => {
      const from = jogTargets.base(actuator, currentSteps(actuator), rigMoving());
      const target = Math.max(0, Math.min(MAX_STEPS, from + Number(btn.dataset.jog)));
      move(actuator, target);
    });
  }
  act.querySelector("form").addEventListener("submit", (e) => {
    e.preventDefault();
    const raw = e.target.elements.target.value.trim();
    move(actuator, raw === "" ? NaN : Number(raw));
  });
}
$("#btn-home").addEventListener("click", async () => {
  if (await move("A", 0)) await move("B", 0);
});
// ZERO changes what every later row's E_L/E_R means: it asks first, and says so.
$("#btn-zero").addEventListener("click", () => {
  const s = state.lastSample;
  setText("#zero-now", s ? `now E_L ${s.el_mm.toFixed(2)} mm, E_R ${s.er_mm.toFixed(2)} mm → both become 0.00 mm` : "");
  const dialog = $("#zero-dialog");
  dialog.returnValue = "";
  dialog.show();
  dialog.querySelector("button[value=cancel]").focus();
});
$("#zero-dialog").addEventListener("close", () => {
  if ($("#zero-dialog").returnValue === "zero") command("/api/rig/zero", {}, "zero encoders");
});
$("#rate").addEventListener("change", (e) => command("/api/rig/rate", { hz: Number(e.target.value) }, `rate ${e.target.value} Hz`));

// --- e-stop: the button (always visible, needs no token) and Escape -----------------------
async function estop(via) {
  const btn = $("#estop");
  btn.classList.remove("flash");
  void btn.offsetWidth;
  btn.classList.add("flash");
  try {
    const answer = await post("/api/rig/stop", { via });
    renderEstop(answer.estop);
    toast("E-STOP sent and acknowledged: both actuators stopped, latched until reset");
    rigMessage("E-STOP acknowledged: latched", "ok");
  } catch (err) {
    // 429 and 503 still latch the daemon: say what did and did not happen.
    const detail = err.status === 429 ? "latched; too many STOPs from this browser, this one was not re-sent to the rig" : describe(err);
    toast(`E-STOP: ${detail}`, true);
    rigMessage(`E-STOP: ${detail}`, "bad");
  }
}
$("#estop").addEventListener("click", () => estop("dashboard-button"));
// Something moves now, or will without another click (a trial, the queue, a scan), or the page
// cannot tell: then the key that says STOP must stop at the first press, dialog or not.
function rigBusy() {
  const st = state.status;
  if (!st || !state.reachable) return true;
  if (rigMoving() || st.trial || trials.running) return true;
  // The events say a trial started before the next status poll does (up to 1 s later).
  const shown = trials.current?.state;
  if (shown === "running" || shown === "paused" || shown === "queued") return true;
  if ((st.queue?.waiting ?? 0) > (st.queue?.held ?? 0)) return true;
  const scan = shapeView.frame?.scan?.state;
  return scan === "scanning" || scan === "stopping";
}
// Esc is the e-stop everywhere. Only with the rig idle does Esc with a dialog open close the
// dialog and do nothing else; while anything is under way it closes every dialog and stops.
// Dialogs open non-modal, so the STOP button stays clickable above them.
document.addEventListener("keydown", (e) => {
  if (e.key !== "Escape" || e.repeat) return;
  e.preventDefault();
  const open = [...document.querySelectorAll("dialog[open]")];
  if (open.length && !rigBusy()) { open[open.length - 1].close("cancel"); return; }
  for (const dialog of open) dialog.close("cancel");
  estop("dashboard-key");
}, { capture: true });

// --- events and the other panels ---------------------------------------------------------
const trials = new TrialsPanel();
const campaign = new CampaignPanel(trials);
const models = new ModelsPanel();
const camera = new CameraPanel();
new CameraEnlarge();
const history = new HistoryPanel();

eventSocket = new LiveSocket("/ws/events", {
  onMessage(ev) {
    const topic = ev.topic || "";
    if (topic.startsWith("trial")) trials.onEvent(topic, ev);
    if (topic.startsWith("campaign") && !topic.endsWith(".annotated")) campaign.onEvent(topic, ev);
    history.onEvent(topic, ev);
    if (topic === "rig") rigMessage(`rig: ${ev.kind}${ev.detail ? ` — ${ev.detail}` : ""}`, ev.kind === "lost" ? "bad" : "");
    if (topic === "estop") { renderEstop(ev); trials.refreshQueue(); }
    if (topic.startsWith("model")) models.refresh();
  },
  onState(s) {
    if (s !== "open") return;
    // Events sent while the socket was down (a daemon restart, a dropped network) never come:
    // on every reconnect the panels they would have refreshed reload what the daemon has now.
    if (eventsOpenedBefore) reloadPanels();
    eventsOpenedBefore = true;
  },
}).start();

let eventsOpenedBefore = false;
function reloadPanels() {
  const loads = [() => models.refresh(), () => history.refresh(), () => trials.refreshQueue(),
    () => trials.refresh(), () => campaign.refresh(),
    () => (camera.hasCalibration ? camera.loadCalibration() : null)];
  // A panel whose reload fails says so itself, or reloads with the next event or poll.
  for (const load of loads) Promise.resolve().then(load).catch(() => {});
  window.cdmsense.panelReloads = (window.cdmsense.panelReloads || 0) + 1;  // for tests
}

pollStatus();
trials.init();
campaign.init();
models.init();
camera.init();
history.init();
signals.init();
window.cdmsense = { state, shapeView, cameraRef, chart, signals, history, jogTargets, get frames() { return frames; } };  // for tests and the console

new ReplayBar($("#replay-bar")).start();
