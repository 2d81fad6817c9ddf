// The lab's page: rigs from the hub's /api/rigs (polled), campaigns started and e-stops sent
// through the hub, archives listed and downloaded from the object store. No framework.

const $ = (id) => document.getElementById(id);

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v;
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v);
  }
  for (const child of children) {
    if (child !== null && child !== undefined) {
      node.append(child instanceof Node ? child : String(child));
    }
  }
  return node;
}

// A request that hangs is given up after this (a hung one must not hold the polling up).
const REQUEST_TIMEOUT_MS = 10000;

async function api(method, path, body) {
  const init = { method, headers: {}, signal: AbortSignal.timeout(REQUEST_TIMEOUT_MS) };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const answer = await fetch(path, init);
  let data = null;
  try { data = await answer.json(); } catch { data = null; }
  return { ok: answer.ok, status: answer.status, statusText: answer.statusText, data };
}

/** The hub's (or the rig's) reason for a refusal, as a sentence; never "undefined". */
function detailText(r) {
  const detail = r.data && r.data.detail;
  if (Array.isArray(detail)) {
    return detail.map((e) => `${(e.loc || []).slice(1).join(".") || "body"}: ${e.msg}`).join("; ");
  }
  if (typeof detail === "string") return detail;
  if (detail !== undefined && detail !== null) return JSON.stringify(detail);
  return r.statusText || "no reason given";
}

/** A request's failure (timed out, the hub gone) as a sentence. */
function failureText(err) {
  return err && err.name === "TimeoutError" ? "the hub did not answer in time" : "the hub does not answer";
}

function banner(text) {
  const b = $("banner");
  b.textContent = text || "";
  b.classList.toggle("hidden", !text);
}

function progressCell(item, what) {
  if (!item) return el("td", { class: "muted" }, "—");
  const p = item.progress || {};
  const done = p.done ?? 0;
  const total = p.total ?? 0;
  const reason = item.reason ? ` — ${item.reason}` : "";
  const trials = p.trials_total ? `, trials ${p.trials_done}/${p.trials_total}` : "";
  return el("td", { "data-kind": what },
    `${what} ${item.id} ${item.state}${reason}`,
    el("br"), el("span", { class: "small muted" }, `${done}/${total} rows${trials}`),
    el("br"), el("progress", { max: String(Math.max(total, 1)), value: String(done) }));
}

function eventsCell(events) {
  const lines = (events || []).slice(-4).map((e) => {
    const d = e.data || {};
    const what = d.state || d.event || d.kind || (d.done !== undefined ? `${d.done}/${d.total}` : "");
    const id = d.trial_id ?? d.campaign_id ?? "";
    return `#${e.seq} ${e.topic} ${id} ${what}`;
  });
  return el("td", { class: "events" }, ...lines.flatMap((l) => [l, el("br")]));
}

async function stopRig(rig) {
  try {
    const r = await api("POST", `/api/rigs/${encodeURIComponent(rig)}/stop`, { via: "hub-button" });
    banner(r.ok ? "" : `STOP ${rig}: ${r.status} ${detailText(r)}`);
  } catch (err) {
    banner(`STOP ${rig}: ${failureText(err)}; not known to have reached the rig`);
  }
  refreshRigs();
}

async function resetRig(rig) {
  try {
    const r = await api("POST", `/api/rigs/${encodeURIComponent(rig)}/cmd/reset`, {});
    banner(r.ok ? "" : `reset ${rig}: ${r.status} ${detailText(r)}`);
  } catch (err) {
    banner(`reset ${rig}: ${failureText(err)}`);
  }
  refreshRigs();
}

let knownRigs = [];

function renderRigs(rigs) {
  const body = $("rig-rows");
  body.replaceChildren();
  if (!rigs.length) {
    body.append(el("tr", {}, el("td", { colspan: "7", class: "muted" }, "no rig in the bucket yet")));
  }
  for (const r of rigs) {
    const latched = r.estop && r.estop.latched;
    const state = latched ? "estopped" : (r.state || "?");
    const interrupted = (r.interrupted_at_start || []).length
      ? el("div", { class: "small bad-text" }, `interrupted at its start: trial ${r.interrupted_at_start.join(", ")}`)
      : null;
    const actions = el("td", {},
      el("button", { type: "button", class: "stop", "data-rig": r.rig, onclick: () => stopRig(r.rig) }, "STOP"),
      " ",
      latched ? el("button", { type: "button", class: "reset", onclick: () => resetRig(r.rig) }, "Reset e-stop") : null);
    body.append(el("tr", { "data-rig": r.rig },
      el("td", {}, el("strong", {}, r.rig), el("div", { class: "small muted" }, r.version || "")),
      el("td", {}, el("span", { class: `presence ${r.presence}` }, r.presence),
        r.silent_s !== null ? el("div", { class: "small muted" }, `heard ${r.silent_s} s ago`) : null),
      el("td", {}, el("span", { class: `state ${state}` }, state),
        latched ? el("div", { class: "small" }, r.estop.detail || "") : null, interrupted),
      progressCell(r.trial, "trial"),
      progressCell(r.campaign, "campaign"),
      eventsCell(r.events),
      actions));
  }
  const names = rigs.map((r) => r.rig);
  if (names.join() !== knownRigs.join()) {
    knownRigs = names;
    const select = $("f-rig");
    const chosen = select.value;
    select.replaceChildren(...names.map((n) => el("option", { value: n }, n)));
    if (names.includes(chosen)) select.value = chosen;
  }
}

let hubUnreachable = false;  // the banner says so; it goes once the hub answers again

async function refreshRigs() {
  try {
    const r = await api("GET", "/api/rigs");
    if (hubUnreachable) { hubUnreachable = false; banner(""); }
    if (r.ok) renderRigs(r.data);
    const s = await api("GET", "/api/stats");
    if (s.ok) {
      const up = s.data.nats.connected;
      const badge = $("badge-nats");
      badge.textContent = up ? `NATS ${s.data.nats.servers}` : "NATS down";
      badge.className = `badge ${up ? "ok" : "bad"}`;
      const lat = s.data.event_latency_ms;
      $("stats").textContent = `${s.data.events} events` +
        (lat.p99 !== null ? `, rig → hub p50 ${lat.p50} ms, p99 ${lat.p99} ms` : "");
    }
  } catch (err) {
    hubUnreachable = true;
    banner(`${failureText(err)}: retrying by itself`);
  }
}

function size(bytes) {
  if (bytes === null || bytes === undefined) return "—";
  return bytes > 1e6 ? `${(bytes / 1e6).toFixed(1)} MB` : `${(bytes / 1e3).toFixed(1)} kB`;
}

async function refreshArchives() {
  let r;
  try { r = await api("GET", "/api/archives"); } catch { return; }  // timed out: next round
  if (!r.ok) return;
  const body = $("archive-rows");
  body.replaceChildren(...r.data.map((a) => el("tr", { "data-name": a.name },
    el("td", {}, a.rig || "?"),
    el("td", {}, `${a.kind || "?"} ${a.id ?? ""}`, a.label ? el("div", { class: "small muted" }, a.label) : null),
    el("td", {}, a.state || ""), el("td", {}, a.rows ?? ""), el("td", {}, size(a.bytes)),
    el("td", { class: "small muted" }, (a.mtime || "").replace("T", " ").slice(0, 19)),
    el("td", {}, el("a", { href: `/api/archives/${a.name.split("/").map(encodeURIComponent).join("/")}`,
      download: a.name.replace(/\//g, "_") }, "download")))));
}

$("campaign-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const start = $("f-start");
  if (start.disabled) return;  // one campaign per click: a double click must not queue two
  start.disabled = true;
  try {
    await startCampaign();
  } finally {
    start.disabled = false;
  }
});

async function startCampaign() {
  const msg = $("f-msg");
  const say = (text, ok) => { msg.textContent = text; msg.className = `small ${ok ? "ok-text" : "bad-text"}`; };
  const rig = $("f-rig").value;
  if (!rig) { say("no rig to start it on: none has reported to the hub yet", false); return; }
  const spec = {
    sections: $("f-sections").value.split(",").map((s) => Number(s.trim())).filter((n) => n),
    repeats: Number($("f-repeats").value), direction: $("f-direction").value,
    max_steps: Number($("f-max").value), increment: Number($("f-inc").value),
    settle_s: Number($("f-settle").value),
  };
  if ($("f-label").value) spec.label = $("f-label").value;
  let r;
  try {
    r = await api("POST", `/api/rigs/${encodeURIComponent(rig)}/campaigns`, spec);
  } catch (err) {
    say(`${failureText(err)}: the campaign may or may not be queued on ${rig} (see its row)`, false);
    return;
  }
  say(r.ok ? `campaign ${r.data.id} queued on ${rig}` : `${r.status}: ${detailText(r)}`, r.ok);
  refreshRigs();
}
$("archives-refresh").addEventListener("click", refreshArchives);

refreshRigs();
refreshArchives();
setInterval(refreshRigs, 1000);
setInterval(refreshArchives, 5000);
