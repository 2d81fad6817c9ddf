// The camera (annotated stream, calibrate, the calibration result); the models panel is
// web/js/models.js.
import { get, post, describe, fieldErrors, hasRoute } from "./api.js";
import { $, setText, markUnavailable, num, toast, escapeHtml } from "./ui.js";


export class CameraPanel {
  constructor() {
    this.panel = $("#panel-camera");
    $("#calib-form").addEventListener("submit", (e) => { e.preventDefault(); this.calibrate(); });
  }

  async init() {
    this.hasStream = await hasRoute("GET", "/api/camera/stream");
    this.hasCalibration = await hasRoute("GET", "/api/calibration");
    if (!this.hasStream && !this.hasCalibration) { markUnavailable(this.panel); return; }
    if (this.hasCalibration) await this.loadCalibration();
    else $("#calib-form").classList.add("hidden");
  }

  /** From the status poll: show the stream while the camera runs, a note when it is off. */
  onStatus(camera) {
    if (!this.hasStream) return;
    const img = $("#camera-img");
    const on = Boolean(camera) && (camera.connected ?? camera.running ?? true) !== false;
    if (on && !img.getAttribute("src")) {
      img.src = "/api/camera/stream";
      setText("#camera-note", "");
      img.onerror = () => { img.removeAttribute("src"); setText("#camera-note", "camera stream lost; retrying"); };
    } else if (!on) {
      if (img.getAttribute("src")) img.removeAttribute("src");
      setText("#camera-note", camera === null ? "no camera (start the daemon with --camera sim|INDEX|URL)"
        : `camera ${camera.state || "off"}${camera.last_error ? `: ${camera.last_error}` : ""}`);
    }
  }

  async loadCalibration() {
    try {
      this.renderCalibration(await get("/api/calibration"));
    } catch (err) {
      $("#calib-result").innerHTML = `<dt>calibration</dt><dd>${err.notAvailable ? "not available in this build" : escapeHtml(describe(err))}</dd>`;
    }
  }

  renderCalibration(c) {
    const cal = c;  // GET /api/calibration: the calibration in force, or null
    if (!cal) { $("#calib-result").innerHTML = "<dt>calibration</dt><dd>none yet</dd>"; return; }
    const keep = ["source", "rms_px", "px_per_mm", "pattern", "square_mm", "image_size", "timestamp", "applied_at"];
    const rows = Object.entries(cal).filter(([k, v]) => keep.includes(k) && v != null);
    if (Array.isArray(cal.views)) rows.push(["views used", `${cal.views.length}${cal.rejected?.length ? ` (${cal.rejected.length} rejected)` : ""}`]);
    for (const w of cal.warnings || []) rows.push(["warning", w]);
    $("#calib-result").innerHTML = rows.slice(0, 10).map(([k, v]) =>
      `<dt>${escapeHtml(k.replaceAll("_", " "))}</dt><dd class="mono">${escapeHtml(typeof v === "number" ? +v.toFixed(4) : Array.isArray(v) ? v.join(" × ") : v)}</dd>`).join("");
  }

  async calibrate() {
    const form = $("#calib-form");
    const button = form.querySelector("button[type=submit]");
    if (button.disabled) return;  // one capture at a time: a second click would start another
    const f = form.elements;
    const number = (v) => (v.trim() === "" ? null : Number(v));
    const body = { pattern: f.pattern.value, square_mm: number(f.square_mm.value), views: number(f.views.value) };
    setText('[data-err="calib"]', `capturing ${body.views ?? "the"} views of the checkerboard … hold it in view and move it between views`);
    button.disabled = true;
    try {
      // The capture takes up to its timeout_s (60 s by default) on the daemon's side.
      const result = await post("/api/calibration/camera/capture", body, { timeoutMs: 75000 });
      setText('[data-err="calib"]', "");
      toast("camera calibrated");
      this.renderCalibration(result);
    } catch (err) {
      const errors = fieldErrors(err);
      setText('[data-err="calib"]', Object.entries(errors).map(([k, v]) => (k === "_form" ? v : `${k}: ${v}`)).join("; "));
    } finally {
      button.disabled = false;
    }
  }
}
