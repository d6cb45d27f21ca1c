// Comparison: POST /comparisons runs CGPD, IDPD and fuzzy on the same exercise and scenario (the metrics
// table mirrors the paper's Table 2), or (compare = modes) therapy modes with one simulated patient.
import { frame, get, post, config, embedViewer, $, esc, fmt, fmtSig, params, clearErrors, showErrors, parseNum,
  checkNumbers, CLINICAL, CLINICAL_LABEL, CONTROLLERS, CONTROLLER_LABEL, EXERCISE_LABEL, JOINTS, VOCAB } from "./api.js";
import { timePlot, COLORS } from "./plots.js";

await frame("compare");
const cfg = await config();
const form = $("#cmp-form");
const patients = (await get("/patients", { limit: 500 })).items;
$("#c-patient").innerHTML = patients.map((p) => `<option value="${p.id}">${esc(p.code)}</option>`).join("")
  || `<option value="">No patients yet</option>`;
$("#c-patient-hint").hidden = patients.length > 0;
if (params().get("patient")) $("#c-patient").value = params().get("patient");
const TYPES = { hip_rom: [0, 0, 40], knee_rom: [1, 5, 60], ankle_rom: [2, -20, 10], gait: [null] };
$("#c-type").innerHTML = Object.keys(TYPES).map((k) => `<option value="${k}">${EXERCISE_LABEL[k]}</option>`).join("");
function setType() {
  const [j, a, b] = TYPES[$("#c-type").value];
  $("#c-min").disabled = $("#c-max").disabled = j === null;
  if (j !== null) { $("#c-min").value = a; $("#c-max").value = b; }
  $("#c-period").value = 6;
}
$("#c-type").addEventListener("change", setType);
$("#c-scenario").addEventListener("change", () => { $("#mm-field").hidden = $("#c-scenario").value !== "mismatch"; });
setType();
// what is compared: the controllers, or the therapy modes (their names, explanations and colours from the config)
const MODE_CHOICES = ["active_assist", "assist_as_needed", "resistive", "transparent"];
const MODE_DEFAULT = new Set(["active_assist", "assist_as_needed", "resistive"]);
$("#c-modes").innerHTML = MODE_CHOICES.map((m) => `<label title="${esc(VOCAB.mode_explanations[m])}"><input type="checkbox"
  name="c-mode" value="${m}"${MODE_DEFAULT.has(m) ? " checked" : ""}> ${esc(VOCAB.mode_labels[m])}</label>`).join(" ");
function setCompare() {
  const modes = $("#c-compare").value === "modes";
  $("#modes-field").hidden = $("#strength-field").hidden = $("#modes-hint").hidden = !modes;
  $("#scenario-field").hidden = modes;
  $("#mm-field").hidden = modes || $("#c-scenario").value !== "mismatch";
  $("#modes-hint").textContent = modes ? "Each mode runs on this patient's leg with the same simulated patient, "
    + "who follows the plan with the strength given: " + MODE_CHOICES.map((m) => `${VOCAB.mode_labels[m]}: ${VOCAB.mode_explanations[m]}`).join(" ") : "";
}
$("#c-compare").addEventListener("change", setCompare);
setCompare();

// stored prescriptions of the chosen patient can be compared as they are
let storedRx = new Map(); // id -> the stored prescription, as the list gave it
async function loadRx() {
  const pid = Number($("#c-patient").value);
  const sel = $("#c-rx");
  sel.innerHTML = `<option value="">Define here</option>`;
  if (!pid) return;
  const page = await get("/prescriptions", { patient_id: pid, limit: 100 });
  storedRx = new Map(page.items.map((r) => [r.id, r]));
  sel.innerHTML += page.items.map((r) => {
    const sp = r.spec;
    const rng = CLINICAL.filter((j) => sp[`${j}_min_deg`] != null).map((j) => `${fmt(sp[`${j}_min_deg`], 0)}…${fmt(sp[`${j}_max_deg`], 0)}°`).join(" ");
    return `<option value="${r.id}">Prescription ${r.id}: ${esc(EXERCISE_LABEL[r.exercise_type] || r.exercise_type)} ${esc(rng)}, ${r.derived.cycles} × ${fmt(r.derived.period_s, 1)} s</option>`;
  }).join("");
  syncRx();
}
let wasStored = false;
/** The fields a stored prescription fixes show its own numbers (they were left at "define here"'s). */
function showStored(r) {
  if (!r) return;
  if (TYPES[r.exercise_type]) $("#c-type").value = r.exercise_type;
  const [j] = TYPES[r.exercise_type] || [null];
  $("#c-min").value = j === null ? "" : r.spec[`${CLINICAL[j]}_min_deg`];
  $("#c-max").value = j === null ? "" : r.spec[`${CLINICAL[j]}_max_deg`];
  $("#c-period").value = r.derived.period_s;
  $("#c-reps").value = r.derived.cycles;
}
function syncRx() {
  const stored = !!$("#c-rx").value;
  if (stored) showStored(storedRx.get(Number($("#c-rx").value)));
  for (const id of ["#c-type", "#c-min", "#c-max", "#c-period", "#c-reps"]) $(id).disabled = stored;
  if (!stored && wasStored) setType(); // back to "define here": the type's defaults
  if (!stored) { const [j] = TYPES[$("#c-type").value]; $("#c-min").disabled = $("#c-max").disabled = j === null; }
  wasStored = stored;
}
$("#c-patient").addEventListener("change", loadRx);
$("#c-rx").addEventListener("change", syncRx);
await loadRx();
embedViewer($("#demo"), cfg, "demo", "Live comparison demo: CGPD, IDPD and fuzzy", "?view=comparison");

const CTRL = CONTROLLERS;
// core.metrics reports settling and rise time as NaN (JSON null) when the response has not settled
// within the window: say so rather than print a dash that reads like "not applicable".
const NOT_SETTLED = new Set(["settling_time", "rise_time"]);
const ROWS = [
  ["settling_time", "Settling time (2 %)", "s", 1, 3],
  ["rise_time", "Rise time (10–90 %)", "s", 1, 3],
  ["overshoot", "Overshoot", "%", 1, 3],
  ["ise", "Steady-state error J<sub>ISE</sub> (ISE)", "rad²·s", 1, 3],
  ["iae", "IAE", "rad·s", 1, 3],
  ["max_error_deg", "Max tracking error", "deg", 1, 3],
  ["rms_error_deg", "RMS tracking error", "deg", 1, 3],
  ["steady_state_error", "Mean |e| over the last 10 %", "deg", 180 / Math.PI, 3],
  ["peak_torque_nm", "Peak torque", "N·m", 1, 3],
  ["rms_torque_nm", "RMS torque", "N·m", 1, 3],
];
let result = null;

// a mode comparison's table: tracking and the patient's part (the session summary's words)
const MODE_ROWS = [
  ["participation_pct", "Participation (patient's share of the positive work)", "%", false],
  ["patient_work_j", "Patient's work", "J", false],
  ["robot_work_j", "Robot's work", "J", false],
  ["interaction_torque_rms_nm", "Interaction torque RMS", "N·m", true],
  ["active_rom_deg", "Range of motion reached", "deg", true],
  ["rms_error_deg", "RMS tracking error", "deg", true],
  ["max_error_deg", "Max tracking error", "deg", true],
  ["rms_torque_nm", "RMS drive torque", "N·m", true],
];
function renderModes(j) {
  const jn = JOINTS[j];
  const m = result.metrics.modes;
  const lanes = Object.keys(m);
  const body = MODE_ROWS.map(([k, label, unit, perJoint]) => `<tr><th>${label} <span class="unit">[${unit}]</span></th>${lanes.map((c) => {
    const v = m[c][k] == null ? null : (perJoint ? m[c][k][jn] : m[c][k]);
    return `<td class="num" data-mode="${esc(c)}" data-metric="${k}">${fmtSig(v, 3)}</td>`; }).join("")}</tr>`).join("")
    + `<tr><th>Guidance per repetition <span class="unit">[%]</span></th>${lanes.map((c) =>
      `<td class="num small" data-mode="${esc(c)}" data-metric="guidance_pct">${(m[c].guidance_pct || []).map((g) => fmt(g, 0)).join(" ")}</td>`).join("")}</tr>`
    + `<tr><th>Stopped for safety</th>${lanes.map((c) => `<td data-mode="${esc(c)}" data-metric="trip">${m[c].trip ? esc(`${m[c].trip.cause.replace(/_/g, " ")} (${m[c].trip.joint}, t = ${fmt(m[c].trip.t, 2)} s)`) : "no"}</td>`).join("")}</tr>`;
  $("#metrics").innerHTML = `<caption class="small muted" style="text-align:left">${esc(CLINICAL_LABEL[CLINICAL[j]])} — this patient's leg with a simulated patient at
      ${fmt(result.metrics.patient_strength_pct, 0)} % strength, ${fmt(result.metrics.duration_s, 1)} s simulated</caption>
    <thead><tr><th>Measure</th>${lanes.map((c) => `<th class="num" scope="col" style="color:${esc(VOCAB.mode_colours[c])}">${esc(VOCAB.mode_labels[c] || c)}</th>`).join("")}</tr></thead><tbody>${body}</tbody>`;
  $("#cmp-hint").textContent = "Participation: the patient's share of the positive work done on the leg. Guidance: the share of the help the robot gives (assist as needed adapts it per repetition).";
  const cv = result.curves;
  const col = (rows) => (rows || []).map((r) => (r ? r[j] : null));
  const colour = (c) => VOCAB.mode_colours[c];
  timePlot($("#cp-angle"), { x: cv.t, yLabel: "angle [deg]", height: 250, series: [
    { label: "reference", data: col(cv.reference_deg), color: COLORS.ref, dash: [6, 4], width: 1.2 },
    ...lanes.map((c) => ({ label: VOCAB.mode_labels[c], data: col(cv[c].clinical_deg), color: colour(c) }))] });
  timePlot($("#cp-error"), { x: cv.t, yLabel: "error [deg]", height: 210,
    series: lanes.map((c) => ({ label: VOCAB.mode_labels[c], data: col(cv[c].error_deg), color: colour(c) })) });
  timePlot($("#cp-torque"), { x: cv.t, yLabel: "interaction torque [N·m]", height: 210,
    series: lanes.map((c) => ({ label: VOCAB.mode_labels[c], data: col(cv[c].interaction_nm), color: colour(c) })) });
}

function renderTable() {
  const j = Number(form.ownerDocument.querySelector("input[name=joint]:checked").value);
  if (result.metrics.compare === "modes") { renderModes(j); return; }
  const jn = JOINTS[j];
  const m = result.metrics.controllers;
  const body = ROWS.map(([k, label, unit, scale, sig]) => {
    const vals = CTRL.map((c) => { const v = m[c] && m[c][k] ? m[c][k][jn] : null; return v == null ? null : v * scale; });
    const finite = vals.filter((v) => v !== null && Number.isFinite(v));
    const best = finite.length > 1 && Math.min(...finite.map(Math.abs)) !== Math.max(...finite.map(Math.abs)) ? Math.min(...finite.map(Math.abs)) : null;
    return `<tr><th>${label} <span class="unit">[${unit}]</span></th>${vals.map((v, i) =>
      `<td class="num${best !== null && v !== null && Math.abs(v) === best ? " best" : ""}" data-ctrl="${CTRL[i]}" data-metric="${k}">${v === null && NOT_SETTLED.has(k) && m[CTRL[i]] && m[CTRL[i]][k] ? "not settled" : fmtSig(v, sig)}</td>`).join("")}</tr>`;
  }).join("");
  $("#metrics").innerHTML = `<caption class="small muted" style="text-align:left">${esc(CLINICAL_LABEL[CLINICAL[j]])} — scenario “${esc(result.metrics.scenario)}”,
      ${fmt(result.metrics.duration_s, 1)} s simulated, ${result.metrics.control_rate_hz ? `sampled control at ${fmt(result.metrics.control_rate_hz, 0)} Hz` : "continuous-time control"}</caption>
    <thead><tr><th>Specification</th>${CTRL.map((c) => `<th class="num" scope="col">${CONTROLLER_LABEL[c]}</th>`).join("")}</tr></thead><tbody>${body}</tbody>`;
  const cv = result.curves;
  const col = (rows) => (rows || []).map((r) => (r ? r[j] : null));
  timePlot($("#cp-angle"), { x: cv.t, yLabel: "angle [deg]", height: 250, series: [
    { label: "reference", data: col(cv.reference_deg), color: COLORS.ref, dash: [6, 4], width: 1.2 },
    ...CTRL.map((c) => ({ label: CONTROLLER_LABEL[c], data: col(cv[c].clinical_deg), color: COLORS[c] }))] });
  timePlot($("#cp-error"), { x: cv.t, yLabel: "error [deg]", height: 210,
    series: CTRL.map((c) => ({ label: CONTROLLER_LABEL[c], data: col(cv[c].error_deg), color: COLORS[c] })) });
  timePlot($("#cp-torque"), { x: cv.t, yLabel: "torque [N·m]", height: 210,
    series: CTRL.map((c) => ({ label: CONTROLLER_LABEL[c], data: col(cv[c].tau_nm), color: COLORS[c] })) });
}
for (const r of document.querySelectorAll("input[name=joint]")) r.addEventListener("change", () => result && renderTable());

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  clearErrors(form);
  const kind = $("#c-type").value;
  const [j] = TYPES[kind];
  if (!checkNumbers(form)) return;
  const rx = { patient_id: Number($("#c-patient").value) || 0, exercise_type: kind, period_s: parseNum($("#c-period").value),
    repetitions: parseNum($("#c-reps").value) };
  if (j !== null) { rx[`${CLINICAL[j]}_min_deg`] = parseNum($("#c-min").value); rx[`${CLINICAL[j]}_max_deg`] = parseNum($("#c-max").value); }
  const stored = Number($("#c-rx").value);
  const bodyJson = { scenario: $("#c-scenario").value, duration_s: parseNum($("#c-duration").value), max_points: 1500 };
  if (stored) bodyJson.prescription_id = stored; else bodyJson.prescription = rx;
  if (bodyJson.scenario === "mismatch") bodyJson.mismatch_factor = parseNum($("#c-mismatch").value);
  const modes = $("#c-compare").value === "modes";
  if (modes) {
    delete bodyJson.scenario;
    bodyJson.compare = "modes";
    bodyJson.modes = Array.from(document.querySelectorAll("input[name=c-mode]:checked")).map((x) => x.value);
    bodyJson.patient_strength_pct = parseNum($("#c-strength").value);
  }
  $("#run").disabled = true;
  $("#run-status").textContent = modes ? "Simulating the modes with the patient…" : "Simulating the three controllers…";
  const t0 = performance.now();
  try {
    result = await post("/comparisons", bodyJson);
    $("#results").hidden = false;
    let show = j;
    if (stored) { // the first joint the stored prescription moves (its spec came with the list)
      const spec = (storedRx.get(stored) || {}).spec || {};
      const k = CLINICAL.findIndex((c) => spec[`${c}_min_deg`] != null);
      show = k >= 0 ? k : null;
    }
    if (show !== null) document.querySelector(`input[name=joint][value="${show}"]`).checked = true;
    renderTable();
    // "Done" once the table shows this comparison (it used to be said before, while the old one was shown)
    $("#run-status").textContent = `Done in ${((performance.now() - t0) / 1000).toFixed(1)} s (comparison ${result.id}).`;
  } catch (e) {
    const aliases = {};
    if (j !== null) {
      for (const pre of ["prescription.", ""]) { aliases[`${pre}${CLINICAL[j]}_min_deg`] = "range-min"; aliases[`${pre}${CLINICAL[j]}_max_deg`] = "range-max"; }
    }
    showErrors(form, e, aliases);
    $("#run-status").textContent = "The server rejected the comparison.";
  } finally {
    $("#run").disabled = false;
  }
});
