// Exercise configuration: presets, clinical-degree range sliders bounded by the
// patient's limits, pace, length, holds, warm-up, controller and gains; the
// planned trajectory previewed by the server (POST /prescriptions/preview, the
// same code that runs the session), whose 422s appear next to their fields.
import { frame, get, post, config, $, $$, esc, fmt, fmtSig, params, clearErrors, showErrors, ApiError,
  CLINICAL, CLINICAL_LABEL, CONTROLLER_LABEL, EXERCISE_LABEL } from "./api.js";
import { timePlot, COLORS } from "./plots.js";

await frame("exercise");
const cfg = await config();
const form = $("#rx-form");
const PRESETS = {
  hip_rom: { moving: [0], ranges: { hip_flexion: [0, 40] } },
  knee_rom: { moving: [1], ranges: { knee_flexion: [5, 60] } },
  ankle_rom: { moving: [2], ranges: { ankle_dorsiflexion: [-20, 10] } },
  combined: { moving: [0, 1, 2], ranges: { hip_flexion: [0, 30], knee_flexion: [5, 45], ankle_dorsiflexion: [-10, 10] } },
  gait: { moving: [], ranges: {} },
};
const SHORT = { hip_flexion: "hip", knee_flexion: "knee", ankle_dorsiflexion: "ankle" };

// ---------------------------------------------------------------- patients
const patients = (await get("/patients", { limit: 500 })).items;
const psel = $("#patient");
psel.innerHTML = patients.map((p) => `<option value="${p.id}">${esc(p.code)} (${esc(p.leg_side)} leg, ${fmt(p.body_mass_kg, 0)} kg)</option>`).join("")
  || `<option value="">No patients — create one first</option>`;
const wanted = Number(params().get("patient"));
if (wanted && patients.some((p) => p.id === wanted)) psel.value = String(wanted);
const patient = () => patients.find((p) => p.id === Number(psel.value));

/** Allowed (lo, hi) per clinical joint: patient ∩ clinical norm ∩ hardware. */
function allowed(j) {
  const p = patient();
  const lo = Math.max(cfg.clinical_norms[j].min_deg, cfg.hardware_limits[j].min_deg, p ? p[`${j}_min_deg`] : -Infinity);
  const hi = Math.min(cfg.clinical_norms[j].max_deg, cfg.hardware_limits[j].max_deg, p ? p[`${j}_max_deg`] : Infinity);
  return [lo, hi];
}

// ---------------------------------------------------------------- presets and range rows
$("#presets").innerHTML = Object.keys(PRESETS).map((k, i) =>
  `<label><input type="radio" name="exercise_type" value="${k}"${i === 0 ? " checked" : ""}> ${EXERCISE_LABEL[k]}</label>`).join("");
$("#range-rows").innerHTML = CLINICAL.map((j) => `
  <div class="range-block" data-joint="${j}">
    <h3><label class="inline" style="font-weight:700"><input type="checkbox" class="use" data-joint="${j}"> ${CLINICAL_LABEL[j]}</label>
      <span class="small muted allowed" data-joint="${j}"></span></h3>
    <div class="grid2">
      ${["min", "max"].map((s) => `<div class="field">
        <label for="${j}_${s}_deg">${s === "min" ? "From" : "To"} <span class="unit">[deg]</span></label>
        <div class="range-pair">
          <input type="range" id="${j}_${s}_r" data-pair="${j}_${s}_deg" step="1" aria-label="${CLINICAL_LABEL[j]} ${s === "min" ? "from" : "to"} slider [deg]">
          <input type="number" id="${j}_${s}_deg" name="${j}_${s}_deg" step="1">
        </div>
        <div class="err" data-err-for="${j}_${s}_deg"></div></div>`).join("")}
    </div>
  </div>`).join("");

function exerciseType() { return form.querySelector("input[name=exercise_type]:checked").value; }

function setBounds() {
  const p = patient();
  $("#patient-limits").textContent = p ? "Assessed limits: " + CLINICAL.map((j) =>
    `${SHORT[j]} ${fmt(p[`${j}_min_deg`], 0)}…${fmt(p[`${j}_max_deg`], 0)}°`).join(", ") : "";
  for (const j of CLINICAL) {
    const [lo, hi] = allowed(j);
    $(`.allowed[data-joint="${j}"]`).textContent = `allowed ${fmt(lo, 0)} to ${fmt(hi, 0)} deg`;
    for (const s of ["min", "max"]) {
      for (const el of [$(`#${j}_${s}_r`), $(`#${j}_${s}_deg`)]) { el.min = lo; el.max = hi; }
    }
  }
}

function applyPreset(kind) {
  const pre = PRESETS[kind];
  CLINICAL.forEach((j, i) => {
    const block = $(`.range-block[data-joint="${j}"]`);
    const moving = pre.moving.includes(i);
    block.hidden = kind === "gait" || (!moving && kind !== "combined");
    const use = block.querySelector("input.use");
    use.checked = moving;
    use.disabled = kind !== "combined";
    const [lo, hi] = allowed(j);
    const [a, b] = pre.ranges[j] || [Math.max(lo, 0), Math.min(hi, 20)];
    setValue(`${j}_min_deg`, Math.min(Math.max(a, lo), hi));
    setValue(`${j}_max_deg`, Math.max(Math.min(b, hi), lo));
  });
  $("#gait-field").hidden = kind !== "gait";
  form.period_s.value = kind === "gait" ? 6 : 8;
  form.hold_s.disabled = kind === "gait";
  if (kind === "gait") form.hold_s.value = 0;
  syncUse();
}

function setValue(name, v) {
  $(`#${name}`).value = v;
  const r = $(`input[data-pair="${name}"]`);
  if (r) r.value = v;
}
function syncUse() {
  for (const use of $$("input.use")) {
    const j = use.dataset.joint;
    for (const s of ["min", "max"]) { $(`#${j}_${s}_deg`).disabled = !use.checked; $(`#${j}_${s}_r`).disabled = !use.checked; }
  }
}

// ---------------------------------------------------------------- controllers and gains
$("#controllers").innerHTML = cfg.controller_names.map((c, i) =>
  `<label><input type="radio" name="controller" value="${c}"${i === 0 ? " checked" : ""}> ${CONTROLLER_LABEL[c] || c}</label>`).join("");
const GAIN_HELP = { Kp: "proportional gain [N·m/rad]", Kd: "derivative gain [N·m·s/rad]", Lambda: "sliding-surface slope [1/s]",
  K_D: "surface feedback [N·m·s/rad]", W: "robust term [N·m]", phi: "boundary layer [rad/s]", gamma: "adaptation rate",
  sigma: "leakage", theta_max: "parameter bound [N·m]", feedforward: "nominal-model feed-forward (0/1)" };
function controller() { return form.querySelector("input[name=controller]:checked").value; }
function renderGains() {
  const defs = cfg.controllers[controller()] || {};
  $("#gain-fields").innerHTML = Object.entries(defs).map(([k, v]) => `<div class="field">
      <label for="gain-${k}">${esc(k)} <span class="unit">${esc(GAIN_HELP[k] || "")}</span></label>
      <input type="text" id="gain-${k}" data-gain="${esc(k)}" value="${esc(Array.isArray(v) ? v.join(", ") : typeof v === "boolean" ? (v ? 1 : 0) : v)}"
        ${$("#custom-gains").checked ? "" : "disabled"} aria-describedby="gain-hint">
      <div class="err" data-err-for="gains.${esc(k)}"></div></div>`).join("")
    + `<div class="hint" id="gain-hint" style="grid-column: 1 / -1">One number for all joints or three (hip, knee, ankle) separated by commas.</div>`;
}
function gains() {
  if (!$("#custom-gains").checked) return null;
  const out = {};
  const defs = cfg.controllers[controller()] || {};
  for (const el of $$("#gain-fields input[data-gain]")) {
    const k = el.dataset.gain;
    const parts = el.value.split(/[,\s]+/).filter(Boolean).map(Number);
    if (typeof defs[k] === "boolean") { out[k] = parts[0] ? 1 : 0; continue; }
    out[k] = parts.length === 1 ? parts[0] : parts;
  }
  return out;
}

// ---------------------------------------------------------------- the request body
function body() {
  const kind = exerciseType();
  const num = (el) => (el.value === "" ? null : Number(el.value));
  const b = { patient_id: Number(psel.value) || 0, exercise_type: kind, controller: controller(), plant: form.plant.value,
    hold_s: num(form.hold_s) ?? 0, warmup_cycles: num(form.warmup_cycles) ?? 0 };
  if (kind === "gait") b.gait_scale = num(form.gait_scale);
  else {
    PRESETS[kind].moving.forEach((i) => {
      const j = CLINICAL[i];
      if (kind === "combined" && !$(`input.use[data-joint="${j}"]`).checked) return;
      b[`${j}_min_deg`] = num($(`#${j}_min_deg`));
      b[`${j}_max_deg`] = num($(`#${j}_max_deg`));
    });
  }
  if (form.querySelector("input[name=pace]:checked").value === "period") b.period_s = num(form.period_s);
  else b.speed_deg_s = num(form.speed_deg_s);
  if (form.querySelector("input[name=length]:checked").value === "repetitions") b.repetitions = num(form.repetitions);
  else b.duration_s = num(form.duration_s);
  const g = gains();
  if (g) b.gains = g;
  if (form.control_rate_hz.value !== "") b.control_rate_hz = num(form.control_rate_hz);
  return b;
}

// ---------------------------------------------------------------- preview
let plot = null;
let seq = 0;
async function preview() {
  const my = ++seq;
  const status = $("#preview-status");
  status.textContent = "Checking with the server…";
  try {
    const r = await post("/prescriptions/preview", body(), { points: 600 });
    if (my !== seq) return;
    clearErrors(form);
    $("#preview-plot").closest(".panel").classList.remove("preview-stale");
    status.textContent = "The server accepts this exercise.";
    const series = [["hip_flexion_deg", "Hip flexion", COLORS.hip], ["knee_flexion_deg", "Knee flexion", COLORS.knee],
      ["ankle_dorsiflexion_deg", "Ankle dorsiflexion", COLORS.ankle]].map(([k, label, color]) => ({ label: `${label} [deg]`, data: r[k], color }));
    plot = timePlot($("#preview-plot"), { x: r.t, series, yLabel: "clinical angle [deg]", height: 260 });
    const d = r.derived;
    const peak = (d.peak_speed_deg_s || []).map((v) => fmt(v, 1)).join(" / ");
    $("#derived").innerHTML = `
      <tr><th>Total duration</th><td class="num">${fmt(d.duration_s, 1)} s</td><th>Cycles</th><td class="num">${d.cycles}</td></tr>
      <tr><th>Period</th><td class="num">${fmt(d.period_s, 2)} s</td><th>Lead-in</th><td class="num">${fmt(d.lead_in_s, 1)} s</td></tr>
      <tr><th>Peak speed hip / knee / ankle</th><td class="num" colspan="3">${peak} deg/s (limit ${fmt(d.speed_limit_deg_s, 0)})</td></tr>
      <tr><th>Stability check</th><td colspan="3">${esc(d.stability && d.stability.message ? d.stability.message : "not checked")}</td></tr>`;
    return r;
  } catch (e) {
    if (my !== seq) return;
    clearErrors(form);
    showErrors(form, e);
    $("#preview-plot").closest(".panel").classList.add("preview-stale");
    status.textContent = e instanceof ApiError && e.status === 422 ? "The server rejects this exercise — see the highlighted field(s)." : "Preview failed.";
    throw e;
  }
}
let timer = null;
function schedulePreview() { clearTimeout(timer); timer = setTimeout(() => preview().catch(() => {}), 350); }

// ---------------------------------------------------------------- wiring
form.addEventListener("input", (ev) => {
  const t = ev.target;
  if (t.dataset && t.dataset.pair) $(`#${t.dataset.pair}`).value = t.value;
  else if (t.id && $(`input[data-pair="${t.id}"]`)) $(`input[data-pair="${t.id}"]`).value = t.value;
  if (t.id === "gait_scale_r") form.gait_scale.value = t.value;
  if (t.id === "gait_scale") $("#gait_scale_r").value = t.value;
  schedulePreview();
});
form.addEventListener("change", (ev) => {
  const t = ev.target;
  if (t.name === "exercise_type") applyPreset(t.value);
  if (t.classList.contains("use")) syncUse();
  if (t.name === "pace") { $("#period-field").hidden = t.value !== "period"; $("#speed-field").hidden = t.value !== "speed"; }
  if (t.name === "length") { $("#reps-field").hidden = t.value !== "repetitions"; $("#duration-field").hidden = t.value !== "duration"; }
  if (t.name === "controller" || t.id === "custom-gains") renderGains();
  if (t.id === "patient") { setBounds(); applyPreset(exerciseType()); history.replaceState(null, "", `?patient=${psel.value}`); }
  schedulePreview();
});
$("#check-rx").addEventListener("click", () => { clearTimeout(timer); preview().catch(() => {}); });
form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  clearTimeout(timer);
  seq++;
  clearErrors(form);
  $("#saved").hidden = true;
  $("#save-rx").disabled = true;
  try {
    const rx = await post("/prescriptions", body());
    const s = await post("/sessions", { prescription_id: rx.id });
    $("#saved").textContent = `Prescription ${rx.id} saved; session ${s.id} scheduled. Opening the live session…`;
    $("#saved").hidden = false;
    location.href = `/static/live.html?session=${s.id}`;
  } catch (e) {
    showErrors(form, e);
    $("#preview-status").textContent = "The server rejects this exercise — see the highlighted field(s).";
  } finally {
    $("#save-rx").disabled = false;
  }
});

setBounds();
renderGains();
applyPreset(exerciseType());
if (patient()) preview().catch(() => {});
else $("#preview-status").textContent = "Create a patient first (Patients page).";
