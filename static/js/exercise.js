// Exercise configuration: presets (opening on the patient's treated joint), clinical-degree range sliders
// bounded by the patient's limits, a CPM-like pace (motion time of one cycle, peak speed or a share of the
// speed limit; pauses at each end added to the cycle), repetitions or duration, warm-up cycles before and
// apart from the repetitions; the engineering settings (controller, plant, gains, control rate) in a section
// closed by default. The planned exercise is previewed by the server (POST /prescriptions/preview, the code
// that runs the session), whose 422s appear next to their fields. A protocol's next session
// (?protocol=ID: GET /protocols/ID/next) fills the form; the form can be saved as a protocol.
import { frame, get, post, config, $, $$, esc, fmt, fmtDuration, parseNum, checkNumbers, params, clearErrors,
  showErrors, ApiError, CLINICAL, CLINICAL_LABEL, CONTROLLER_LABEL, EXERCISE_LABEL, EXERCISE_JOINT, PLANT_LABEL,
  JOINTS, MOTIONS, COLORS, VOCAB } from "./api.js";
import { timePlot } from "./plots.js";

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
// the form's own fields that carry an API field under another name
const ALIASES = { duration_s: "duration_min" };

// ---------------------------------------------------------------- patients
const patients = (await get("/patients", { limit: 500 })).items;
const psel = $("#patient");
psel.innerHTML = patients.map((p) => `<option value="${p.id}">${esc(p.code)} (${esc(p.leg_side)} leg, ${fmt(p.body_mass_kg, 0)} kg)</option>`).join("")
  || `<option value="">No patients — create one first</option>`;
const wanted = Number(params().get("patient"));
if (wanted && patients.some((p) => p.id === wanted)) psel.value = String(wanted);
const patient = () => patients.find((p) => p.id === Number(psel.value));
let protocol = null; // the protocol whose next session fills the form (GET /protocols/{id}/next)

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
          <input type="text" inputmode="decimal" id="${j}_${s}_deg" name="${j}_${s}_deg">
        </div>
        <div class="err" data-err-for="${j}_${s}_deg"></div></div>`).join("")}
    </div>
  </div>`).join("");
$("#plant").innerHTML = cfg.plants.map((k) => `<option value="${k}"${k === "patient" ? " selected" : ""}>${esc(PLANT_LABEL[k] || k)}</option>`).join("");
$("#speed-limit-hint").textContent = `Speed limit: ${fmt(cfg.speed_limit_deg_s, 0)} °/s. The planned peak speed of every joint stays below it.`;

function exerciseType() { return form.querySelector("input[name=exercise_type]:checked").value; }
function setExercise(kind) { form.querySelector(`input[name=exercise_type][value="${kind}"]`).checked = true; applyPreset(kind); }

function setBounds() {
  const p = patient();
  $("#patient-limits").textContent = p ? "Assessed limits: " + CLINICAL.map((j) =>
    `${SHORT[j]} ${fmt(p[`${j}_min_deg`], 0)}…${fmt(p[`${j}_max_deg`], 0)}°`).join(", ") : "";
  for (const j of CLINICAL) {
    const [lo, hi] = allowed(j);
    $(`.allowed[data-joint="${j}"]`).textContent = `allowed ${fmt(lo, 0)} to ${fmt(hi, 0)}°`;
    for (const s of ["min", "max"]) {
      for (const el of [$(`#${j}_${s}_r`), $(`#${j}_${s}_deg`)]) { el.min = lo; el.max = hi; }
    }
  }
}

/** The ends of the range in words: the ankle's are dorsi- and plantarflexion. */
function holdLabels(kind) {
  const j = EXERCISE_JOINT[kind];
  const [low, high] = j ? MOTIONS[j] : ["extension", "flexion"];
  const note = kind === "combined" ? " (the ankle's " + MOTIONS.ankle[1] + ")" : "";
  const noteLow = kind === "combined" ? " (the ankle's " + MOTIONS.ankle[0] + ")" : "";
  $("#hold-high-label").innerHTML = `Pause at the ${high} end${note} <span class="unit">[s]</span>`;
  $("#hold-low-label").innerHTML = `Pause at the ${low} end${noteLow} <span class="unit">[s]</span>`;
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
  for (const el of [form.hold_flexion_s, form.hold_extension_s, form.warmup_cycles]) {
    el.disabled = kind === "gait";
    if (kind === "gait") el.value = 0;
  }
  holdLabels(kind);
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

// ---------------------------------------------------------------- controllers and gains (engineering)
$("#controllers").innerHTML = cfg.controller_names.map((c, i) =>
  `<label><input type="radio" name="controller" value="${c}"${i === 0 ? " checked" : ""}> ${CONTROLLER_LABEL[c] || c}</label>`).join("");
const GAIN_HELP = { Kp: "proportional gain [N·m/rad]", Kd: "derivative gain [N·m·s/rad]", Lambda: "sliding-surface slope [1/s]",
  K_D: "surface feedback [N·m·s/rad]", W: "robust term [N·m]", phi: "boundary layer [rad/s]", gamma: "adaptation rate",
  sigma: "leakage", theta_max: "parameter bound [N·m]", feedforward: "nominal-model feed-forward (0/1)" };
function controller() { return form.querySelector("input[name=controller]:checked").value; }
/** The controller's defaults, and what the chosen plant's scenario uses instead (CGPD's ankle on "patient"). */
function gainDefaults() {
  return { ...(cfg.controllers[controller()] || {}), ...((cfg.plant_gains[form.plant.value] || {})[controller()] || {}) };
}
function renderGains(values = null) {
  const defs = gainDefaults();
  const shown = { ...defs, ...(values || {}) };
  $("#gain-fields").innerHTML = Object.entries(shown).filter(([k]) => k in defs).map(([k, v]) => `<div class="field">
      <label for="gain-${k}">${esc(k)} <span class="unit">${esc(GAIN_HELP[k] || "")}</span></label>
      <input type="text" id="gain-${k}" data-gain="${esc(k)}" value="${esc(Array.isArray(v) ? v.join("; ") : typeof v === "boolean" ? (v ? 1 : 0) : v)}"
        ${$("#custom-gains").checked ? "" : "disabled"} aria-describedby="gain-hint">
      <div class="err" data-err-for="gains.${esc(k)}"></div></div>`).join("")
    + `<div class="hint" id="gain-hint" style="grid-column: 1 / -1">One number for all joints, or three (hip; knee; ankle) separated by semicolons or spaces (a comma may be a decimal comma).</div>`;
}
function gains() {
  if (!$("#custom-gains").checked) return null;
  const out = {};
  const defs = gainDefaults();
  for (const el of $$("#gain-fields input[data-gain]")) {
    const k = el.dataset.gain;
    const parts = el.value.split(/[;\s]+/).filter(Boolean).map(parseNum);
    if (typeof defs[k] === "boolean") { out[k] = parts[0] ? 1 : 0; continue; }
    out[k] = parts.length === 1 ? parts[0] : parts;
  }
  return out;
}

// ---------------------------------------------------------------- therapy mode (issue 13)
// the modes, their labels and the therapist's explanations come from app/vocabulary.py (VOCAB)
$("#modes").innerHTML = VOCAB.modes.map((m, i) =>
  `<label><input type="radio" name="mode" value="${m}"${i === 0 ? " checked" : ""}> ${esc(VOCAB.mode_labels[m])}</label>`).join("");
const therapyMode = () => form.querySelector("input[name=mode]:checked").value;
function showMode() {
  const m = therapyMode();
  $("#mode-explanation").textContent = VOCAB.mode_explanations[m];
  $("#guidance-field").hidden = !VOCAB.guided_modes.includes(m);
  $("#resistance-field").hidden = m !== "resistive";
  $("#effort-field").hidden = m === "passive";
}
showMode();
function modeFields(b) {
  const m = therapyMode();
  b.mode = m;
  if (m === "passive") return;
  const num = (el) => parseNum(el.value);
  if (VOCAB.guided_modes.includes(m)) b.guidance_pct = num(form.guidance_pct);
  if (m === "resistive" && form.resistance_nm.value.trim() !== "") b.resistance_nm = num(form.resistance_nm);
  b.patient_strength_pct = num(form.patient_strength_pct);
  b.patient_fatigue = form.patient_fatigue.checked;
}

// ---------------------------------------------------------------- the request body
const paceMode = () => form.querySelector("input[name=pace]:checked").value;
const lengthMode = () => form.querySelector("input[name=length]:checked").value;
function body() {
  const kind = exerciseType();
  const num = (el) => parseNum(el.value);
  const b = { patient_id: Number(psel.value) || 0, exercise_type: kind, controller: controller(), plant: form.plant.value,
    hold_flexion_s: num(form.hold_flexion_s) ?? 0, hold_extension_s: num(form.hold_extension_s) ?? 0,
    warmup_cycles: num(form.warmup_cycles) ?? 0 };
  if (kind === "gait") { const g = num(form.gait_scale); b.gait_scale = g === null ? null : g / 100; }
  else {
    PRESETS[kind].moving.forEach((i) => {
      const j = CLINICAL[i];
      if (kind === "combined" && !$(`input.use[data-joint="${j}"]`).checked) return;
      b[`${j}_min_deg`] = num($(`#${j}_min_deg`));
      b[`${j}_max_deg`] = num($(`#${j}_max_deg`));
    });
  }
  const pace = paceMode();
  if (pace === "period") b.period_s = num(form.period_s);
  else if (pace === "speed") b.speed_deg_s = num(form.speed_deg_s);
  else b.speed_percent = num(form.speed_percent);
  if (lengthMode() === "repetitions") b.repetitions = num(form.repetitions);
  else { const m = num(form.duration_min); b.duration_s = m === null ? null : Math.round(m * 60 * 1000) / 1000; }
  modeFields(b);
  const g = gains();
  if (g && b.mode === "passive") b.gains = g;
  if (form.control_rate_hz.value.trim() !== "") b.control_rate_hz = num(form.control_rate_hz);
  if (protocol && protocol.prescription.patient_id === b.patient_id) b.protocol_id = protocol.protocol_id;
  return b;
}

/** Put a stored prescription body (a protocol's next session) into the form. */
function fillFrom(spec) {
  setExercise(spec.exercise_type);
  for (const j of CLINICAL) {
    const use = $(`input.use[data-joint="${j}"]`);
    if (spec[`${j}_min_deg`] != null) {
      if (spec.exercise_type === "combined") use.checked = true;
      setValue(`${j}_min_deg`, spec[`${j}_min_deg`]);
      setValue(`${j}_max_deg`, spec[`${j}_max_deg`]);
    } else if (spec.exercise_type === "combined") use.checked = false;
  }
  syncUse();
  if (spec.exercise_type === "gait") { form.gait_scale.value = Math.round(100 * (spec.gait_scale ?? 1)); $("#gait_scale_r").value = form.gait_scale.value; }
  const pace = spec.speed_deg_s != null ? "speed" : spec.speed_percent != null ? "percent" : "period";
  form.querySelector(`input[name=pace][value=${pace}]`).checked = true;
  if (spec.period_s != null) form.period_s.value = spec.period_s;
  if (spec.speed_deg_s != null) form.speed_deg_s.value = spec.speed_deg_s;
  if (spec.speed_percent != null) form.speed_percent.value = spec.speed_percent;
  showPace();
  const len = spec.duration_s != null ? "duration" : "repetitions";
  form.querySelector(`input[name=length][value=${len}]`).checked = true;
  if (spec.repetitions != null) form.repetitions.value = spec.repetitions;
  if (spec.duration_s != null) form.duration_min.value = Math.round(spec.duration_s / 6) / 10;
  showLength();
  form.hold_flexion_s.value = spec.hold_flexion_s ?? 0;
  form.hold_extension_s.value = spec.hold_extension_s ?? 0;
  form.warmup_cycles.value = spec.warmup_cycles ?? 0;
  form.querySelector(`input[name=controller][value="${spec.controller || "cgpd"}"]`).checked = true;
  form.plant.value = spec.plant || "patient";
  $("#custom-gains").checked = !!spec.gains;
  renderGains(spec.gains);
  form.control_rate_hz.value = spec.control_rate_hz ?? "";
  form.querySelector(`input[name=mode][value="${spec.mode || "passive"}"]`).checked = true;
  if (spec.guidance_pct != null) { form.guidance_pct.value = spec.guidance_pct; $("#guidance_pct_r").value = spec.guidance_pct; }
  if (spec.patient_strength_pct) { form.patient_strength_pct.value = spec.patient_strength_pct; $("#patient_strength_pct_r").value = spec.patient_strength_pct; }
  form.resistance_nm.value = spec.resistance_nm ?? "";
  form.patient_fatigue.checked = !!spec.patient_fatigue;
  showMode();
}

// ---------------------------------------------------------------- preview
let seq = 0;
const perJoint = (v, d = 1) => (v || []).map((x) => fmt(x, d)).join(" / ");
async function preview() {
  const my = ++seq;
  const status = $("#preview-status");
  clearErrors(form);
  if (!checkNumbers(form)) {
    status.textContent = "A field does not hold a number — see the highlighted field(s).";
    $("#preview-plot").closest(".panel").classList.add("preview-stale");
    return null;
  }
  status.textContent = "Checking with the server…";
  try {
    const r = await post("/prescriptions/preview", body(), { points: 600 });
    if (my !== seq) return null;
    clearErrors(form);
    $("#preview-plot").closest(".panel").classList.remove("preview-stale");
    status.textContent = "The server accepts this exercise.";
    const series = CLINICAL.map((j) => ({ label: `${CLINICAL_LABEL[j]} [deg]`, data: r[`${j}_deg`], color: COLORS[SHORT[j]] }));
    timePlot($("#preview-plot"), { x: r.t, series, yLabel: "clinical angle [deg]", height: 260 });
    const d = r.derived;
    const pauses = d.hold_flexion_s || d.hold_extension_s
      ? ` (motion ${fmt(d.motion_period_s, 1)} s + pauses ${fmt(d.hold_flexion_s, 1)} s and ${fmt(d.hold_extension_s, 1)} s)` : "";
    $("#derived").innerHTML = `
      <tr><th>Total duration</th><td class="num" id="d-total">${fmtDuration(d.duration_s)}</td>
        <th>Repetitions</th><td class="num" id="d-reps">${d.cycles}${d.warmup_cycles ? ` + ${d.warmup_cycles} warm-up` : ""}</td></tr>
      <tr><th>One cycle</th><td class="num" colspan="3" id="d-cycle">${fmt(d.period_s, 1)} s${pauses}</td></tr>
      <tr><th>Move to the start</th><td class="num" colspan="3">${d.lead_in_s ? `${fmt(d.lead_in_s, 1)} s from rest` : "none (starts at rest)"}</td></tr>
      ${d.therapy ? `<tr><th>Therapy mode</th><td colspan="3" id="d-mode">${esc(VOCAB.mode_labels[d.mode])}${d.therapy.guidance_pct != null
        ? `, guidance ${fmt(d.therapy.guidance_pct, 0)} %` : ""}; simulated patient ${fmt(d.therapy.patient_strength_pct, 0)} % effort${
        d.therapy.patient_fatigue ? ", tiring" : ""}; the robot stops if the patient and it push against each other with more than ${
        JOINTS.map((j) => fmt(d.therapy.interaction_limit_nm[j], 0)).join(" / ")} N·m (hip / knee / ankle)</td></tr>` : ""}
      <tr><th>Peak speed hip / knee / ankle</th><td class="num" colspan="3" id="d-speed">${perJoint(d.peak_speed_deg_s)} °/s
        (speed limit ${fmt(d.speed_limit_deg_s, 0)} °/s)</td></tr>`;
    $("#engineering-derived").innerHTML = `
      <tr><th>Stability check</th><td>${esc(d.stability && d.stability.message ? d.stability.message : "not checked")}</td></tr>
      <tr><th>Control rate</th><td>${d.control_rate_hz ? `${fmt(d.control_rate_hz, 0)} Hz` : "continuous time"}</td></tr>
      <tr><th>Plant</th><td>${esc(d.scenario ? d.scenario.description : "")}</td></tr>`;
    return r;
  } catch (e) {
    if (my !== seq) return null;
    clearErrors(form);
    const first = showErrors(form, e, ALIASES);
    if (first && first.closest("#engineering")) $("#engineering").open = true;   // the message is in there
    $("#preview-plot").closest(".panel").classList.add("preview-stale");
    status.textContent = e instanceof ApiError && e.status === 422 ? "The server rejects this exercise — see the highlighted field(s)." : "Preview failed.";
    return null;
  }
}
let timer = null;
function schedulePreview() { clearTimeout(timer); timer = setTimeout(preview, 350); }

// ---------------------------------------------------------------- wiring
function showPace() {
  const m = paceMode();
  $("#period-field").hidden = m !== "period"; $("#speed-field").hidden = m !== "speed"; $("#percent-field").hidden = m !== "percent";
}
function showLength() {
  $("#reps-field").hidden = lengthMode() !== "repetitions"; $("#duration-field").hidden = lengthMode() !== "duration";
}
form.addEventListener("input", (ev) => {
  const t = ev.target;
  if (t.dataset && t.dataset.pair) $(`#${t.dataset.pair}`).value = t.value;
  else if (t.id && $(`input[data-pair="${t.id}"]`)) {
    const v = parseNum(t.value);
    if (Number.isFinite(v)) $(`input[data-pair="${t.id}"]`).value = v;
  }
  if (t.id === "gait_scale_r") form.gait_scale.value = t.value;
  if (t.id === "gait_scale") { const v = parseNum(t.value); if (Number.isFinite(v)) $("#gait_scale_r").value = v; }
  if (t.closest("#protocol-box")) return;
  schedulePreview();
});
form.addEventListener("change", (ev) => {
  const t = ev.target;
  if (t.closest("#protocol-box")) return;
  if (t.name === "exercise_type") applyPreset(t.value);
  if (t.classList.contains("use")) syncUse();
  if (t.name === "pace") showPace();
  if (t.name === "length") showLength();
  if (t.name === "mode") showMode();
  if (t.name === "controller" || t.name === "plant" || t.id === "custom-gains") renderGains();
  if (t.id === "patient") {
    setBounds();
    applyPreset(openingExercise(patient()));
    history.replaceState(null, "", `?patient=${psel.value}`);
  }
  schedulePreview();
});
$("#check-rx").addEventListener("click", () => { clearTimeout(timer); preview(); });
form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  clearTimeout(timer);
  seq++;
  clearErrors(form);
  $("#saved").hidden = true;
  if (!checkNumbers(form)) { $("#preview-status").textContent = "A field does not hold a number — see the highlighted field(s)."; return; }
  $("#save-rx").disabled = true;
  try {
    const rx = await post("/prescriptions", body());
    const s = await post("/sessions", { prescription_id: rx.id });
    $("#saved").textContent = `Prescription ${rx.id} saved; session ${s.id} scheduled. Opening the live session…`;
    $("#saved").hidden = false;
    location.href = `/static/live.html?session=${s.id}`;
  } catch (e) {
    const first = showErrors(form, e, ALIASES);
    if (first && first.closest("#engineering")) $("#engineering").open = true;
    $("#preview-status").textContent = "The server rejects this exercise — see the highlighted field(s).";
  } finally {
    $("#save-rx").disabled = false;
  }
});
$("#save-protocol").addEventListener("click", async () => {
  const box = $("#protocol-box");
  clearErrors(form);
  $("#protocol-saved").hidden = true;
  if (!checkNumbers(form)) return;
  const p = patient();
  try {
    const saved = await post(`/patients/${p.id}/protocols`, { name: $("#protocol-name").value, prescription: body(),
      progression_deg: parseNum($("#progression_deg").value) ?? 0, progression_end: $("#progression_end").value });
    $("#protocol-saved").textContent = `Protocol “${saved.name}” saved for ${p.code}. Its next session opens from the patient's page.`;
    $("#protocol-saved").hidden = false;
  } catch (e) {
    showErrors(form, e, ALIASES);
    box.open = true;
  }
});

/** The exercise the page opens on: the patient's treated joint, else hip ROM. */
function openingExercise(p) {
  const byJoint = Object.fromEntries(Object.entries(EXERCISE_JOINT).map(([k, j]) => [j, k]));
  return (p && byJoint[p.treated_joint]) || "hip_rom";
}

setBounds();
renderGains();
setExercise(openingExercise(patient()));
const pid = Number(params().get("protocol"));
if (pid) {
  try {
    protocol = await get(`/protocols/${pid}/next`);
    if (patients.some((p) => p.id === protocol.prescription.patient_id)) {
      psel.value = String(protocol.prescription.patient_id);
      setBounds();
    }
    fillFrom(protocol.prescription);
    const prog = Object.entries(protocol.joints).map(([j, v]) => `${CLINICAL_LABEL[j]} ${fmt(v.next_deg[0], 0)}…${fmt(v.next_deg[1], 0)}°`
      + (v.capped ? ` (capped at the allowed ${fmt(v.allowed_deg[0], 0)}…${fmt(v.allowed_deg[1], 0)}°)` : "")).join(", ");
    $("#protocol-banner").innerHTML = `Protocol <strong>${esc(protocol.name)}</strong>, session ${protocol.completed_sessions + 1}:
      ${esc(prog)}${protocol.progression_deg ? ` — +${fmt(protocol.progression_deg, 0)}° per completed session (${protocol.completed_sessions} so far), never beyond the assessed limits` : ""}.`;
    $("#protocol-banner").hidden = false;
  } catch (e) {
    $("#protocol-banner").className = "banner warn";
    $("#protocol-banner").textContent = `The protocol could not be loaded: ${e instanceof ApiError ? e.text() : e}`;
    $("#protocol-banner").hidden = false;
  }
}
showPace();
showLength();
if (patient()) preview();
else $("#preview-status").textContent = "Create a patient first (Patients page).";
document.querySelector("main").dataset.ready = "true"; // the page is filled in (the browser tests wait for it)
