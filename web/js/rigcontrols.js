// Rig controls beyond the raw move form: jogs that add up, and the RFS racks (slide, home).
import { post, describe } from "./api.js";
import { $, setText } from "./ui.js";

/**
 * The target a jog adds to. Quick clicks must add up: three +100 clicks while the actuator is
 * still moving end at +300, so a jog adds to the last target this page commanded, not to the
 * live position (which lags the motion). The last target is dropped, and the live position used
 * again, once the rig has been seen still for a while after it was set (something else may have
 * moved it since: a trial, another browser, the e-stop), when a move is refused, and at an e-stop.
 */
export class JogTargets {
  constructor({ holdMs = 1500 } = {}) {
    this.holdMs = holdMs;
    this.last = new Map();
  }

  /** The base for a jog of `actuator`: the last target while it is current, else `live`. */
  base(actuator, live, moving, now = performance.now()) {
    const last = this.last.get(actuator);
    if (last && (moving || now - last.at < this.holdMs)) return last.target;
    this.last.delete(actuator);
    return live;
  }

  set(actuator, target, now = performance.now()) { this.last.set(actuator, { target, at: now }); }

  /** The move to `target` was refused or failed: the rig is not heading there. */
  refused(actuator, target) {
    if (this.last.get(actuator)?.target === target) this.last.delete(actuator);
  }

  clear() { this.last.clear(); }
}

const SIDES = { L: "left rack (L)", R: "right rack (R)", B: "both racks" };

/**
 * The RFS racks: where they are (mm and counts), whether their encoders count from the home
 * switches, SLIDE to a depth in mm (or a section's depth) for the left, the right or both, and
 * HOME. Needs the firmware's `slide` capability (HOME its `home` capability); without it the
 * racks are moved by hand and the controls say so.
 */
export class RackControls {
  constructor(geometry, message) {
    this.mmPerCount = geometry.mm_per_count || 0.02;
    this.sections = geometry.section_depths_mm || [];
    this.message = message;
    this.box = $("#racks");
    this.caps = null;
    const preset = $("#slide-preset");
    preset.innerHTML = '<option value="">custom depth</option>' + this.sections
      .map((d, i) => `<option value="${d}">section ${i + 1} (${Number(d).toFixed(2)} mm)</option>`).join("");
    preset.addEventListener("change", () => {
      if (preset.value !== "") $("#slide-target").value = Number(preset.value).toFixed(2);
    });
    $("#slide-target").addEventListener("input", () => { preset.value = ""; });
    $("#slide-form").addEventListener("submit", (e) => {
      e.preventDefault();
      this.slide(e.submitter?.value || "B");
    });
    for (const btn of this.box.querySelectorAll("[data-home]")) {
      btn.addEventListener("click", () => this.home(btn.dataset.home));
    }
  }

  /** From the status poll: the firmware's capabilities and the racks' latest sample. */
  onStatus(rig) {
    const caps = rig?.hello?.caps ?? null;
    const key = caps ? caps.join("+") : "";
    if (key !== this.caps) {
      this.caps = key;
      const slide = Boolean(caps?.includes("slide"));
      const home = Boolean(caps?.includes("home"));
      $("#rack-controls").disabled = !slide;
      for (const btn of this.box.querySelectorAll("[data-home]")) {
        btn.hidden = !home;
      }
      setText("#rack-hint", !caps ? "waiting for the rig's HELLO"
        : !slide ? "This firmware has no motorised racks (no `slide` capability): slide the sensors by hand; the trial asks for it."
        : home ? "Home drives a rack back to its home switch (retracted end) and makes that E = 0 mm."
        : "No home switches on this rig (no `home` capability): zero the encoders with the sensor tips at the CDM base.");
    }
    const s = rig?.latest_sample;
    if (s) this.render(s.el_counts, s.er_counts, s.homed_l, s.homed_r);
  }

  render(elCounts, erCounts, homedL, homedR) {
    const mm = (c) => (c * this.mmPerCount).toFixed(2);
    setText("#rack-L", `${mm(elCounts)} mm`);
    setText("#rack-R", `${mm(erCounts)} mm`);
    setText("#rack-L-counts", `${elCounts} counts`);
    setText("#rack-R-counts", `${erCounts} counts`);
    const homed = [homedL && "L", homedR && "R"].filter(Boolean);
    setText("#rack-homed", homed.length === 2 ? "both homed" : homed.length ? `${homed[0]} homed` : "not homed");
  }

  async slide(side) {
    const raw = $("#slide-target").value.trim();
    const mm = raw === "" ? NaN : Number(raw);
    const target = Math.round(mm / this.mmPerCount);
    // 1e308 mm is a finite number of mm but no number of counts ("Infinity counts").
    if (!Number.isFinite(mm) || !Number.isSafeInteger(target)) {
      this.message("rack target: a depth in mm, e.g. 41.25", "bad");
      return false;
    }
    return this.send("/api/rig/slide", { side, target }, `slide ${SIDES[side]} → ${mm.toFixed(2)} mm (${target} counts)`);
  }

  home(side) {
    return this.send("/api/rig/home", { side }, `home ${SIDES[side]}`);
  }

  async send(path, body, what) {
    try {
      await post(path, body);
      this.message(`${what}: ok`, "ok");
      return true;
    } catch (err) {
      this.message(`${what}: ${describe(err)}`, "bad");
      return false;
    }
  }
}
