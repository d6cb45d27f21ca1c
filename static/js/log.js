// Session log and printable report: the clinical record (GET /sessions/{id}/record: patient, diagnosis,
// therapist, date and time with the time zone, exercise, prescribed vs achieved range within the exercise,
// repetitions, pauses and stops with their reasons), the therapist's comments (PUT /sessions/{id}/note) and a
// sign-off line; uPlot plots of the stored samples; exports; the engineering metrics in an appendix.
import { frame, get, put, $, esc, fmt, fmtSig, fmtDate, fmtDuration, params, badge, eventText, rangeText, ApiError,
  API, JOINTS, VOCAB, CLINICAL, CLINICAL_LABEL, CONTROLLER_LABEL, EXERCISE_LABEL, PLANT_LABEL, showErrors, clearErrors } from "./api.js";
import { timePlot, columns, COLORS } from "./plots.js";
// (the plots draw the mean of each point's run of samples: the service answers max_points from its
// min / max / mean pyramid, so a long session loads in the time of a short one)

await frame("history");
const sid = Number(params().get("session"));
if (!sid) { location.replace("/static/history.html"); throw new Error("no session"); }
$("#printed").textContent = fmtDate(new Date());
for (const ext of ["csv", "json", "parquet", "c3d"]) $(`#export-${ext}`).href = `${API}/sessions/${sid}/export.${ext}`;
$("#export-fhir").href = `${API}/sessions/${sid}/export.fhir.json`;
$("#print").addEventListener("click", () => window.print());

let s, rx, pat, sum, evs, rec;
try {
  s = await get(`/sessions/${sid}`);
  [rx, pat, sum, evs, rec] = await Promise.all([get(`/prescriptions/${s.prescription_id}`), get(`/patients/${s.patient_id}`),
    get(`/sessions/${sid}/summary`), get(`/sessions/${sid}/events`, { limit: 1000 }), get(`/sessions/${sid}/record`)]);
} catch (e) {
  $("#load-error").hidden = false;
  $("#load-error").textContent = `Cannot load session ${sid}: ${e instanceof ApiError ? e.text() : e}`;
  throw e;
}
document.title = `Session ${sid} log · Rehab robot dashboard`;
$("#title").textContent = `Session ${sid} · ${pat.code}`;
if (s.state === "running" || s.state === "paused" || s.state === "scheduled") {
  $("#to-live").hidden = false;
  $("#to-live").href = `/static/live.html?session=${sid}`;
}

// ---------------------------------------------------------------- the clinical record
const sp = rx.spec, dv = rx.derived;
const plan = [`${dv.cycles} repetitions of ${fmt(dv.period_s, 1)} s`];
if (dv.hold_flexion_s || dv.hold_extension_s) plan.push(`pauses ${fmt(dv.hold_flexion_s, 1)} s at the flexion end and ${fmt(dv.hold_extension_s, 1)} s at the extension end`);
else if (sp.hold_s) plan.push(`pauses of ${fmt(sp.hold_s, 1)} s at each end within the cycle`);
if (dv.warmup_cycles) plan.push(`${dv.warmup_cycles} warm-up cycles before`);
else if (sp.warmup_cycles) plan.push(`the first ${sp.warmup_cycles} at a reduced range`);
plan.push(`${fmtDuration(dv.duration_s)} planned`);
const when = rec.started_at ? `${fmtDate(rec.started_at)} – ${rec.ended_at ? fmtDate(rec.ended_at) : "still running"}`
  : `not started (scheduled ${fmtDate(rec.created_at)})`;
$("#facts").innerHTML = `
  <dt>Patient</dt><dd>${esc(pat.code)}, ${esc(pat.leg_side)} leg${pat.treated_joint ? `, treated joint: ${esc(pat.treated_joint)}` : ""}</dd>
  <dt>Diagnosis and notes</dt><dd>${esc(pat.notes || "–")}</dd>
  <dt><label for="therapist">Therapist</label></dt><dd><input id="therapist" type="text" maxlength="120" class="print-as-text"
    value="${esc(rec.therapist || "")}" style="max-width: 22rem"><div class="err" data-err-for="therapist"></div></dd>
  <dt>Date and time</dt><dd id="when">${esc(when)}</dd>
  <dt>Session</dt><dd>${sid}: ${badge(s.state, s)}${s.end_reason ? ` — ${esc(s.end_reason)}` : ""}</dd>
  <dt>Exercise</dt><dd>${esc(EXERCISE_LABEL[rx.exercise_type] || rx.exercise_type)}: ${esc(rangeText(sp))}</dd>
  <dt>Plan</dt><dd>${esc(plan.join("; "))}</dd>
  <dt>Repetitions done</dt><dd id="reps-done">${rec.repetitions ?? "–"} of ${rec.repetitions_prescribed ?? "–"}</dd>
  <dt>Duration</dt><dd>${fmtDuration(rec.duration_s)}</dd>`;
$("#comments").value = rec.note ? rec.note.comments : "";
const mirror = () => { $("#comments-print").textContent = $("#comments").value || "No comments."; };
mirror();
$("#comments").addEventListener("input", mirror);
$("#save-note").addEventListener("click", async () => {
  const box = $("#comments-box");
  clearErrors(box);
  try {
    const n = await put(`/sessions/${sid}/note`, { therapist: $("#therapist").value, comments: $("#comments").value });
    $("#note-status").textContent = `Saved ${fmtDate(n.updated_at)} by ${n.updated_by}.`;
  } catch (e) { showErrors(box, e); }
});
if (rec.note) $("#note-status").textContent = `Last saved ${fmtDate(rec.note.updated_at)} by ${rec.note.updated_by || "–"}.`;

// ---------------------------------------------------------------- ROM achieved (within the exercise) vs prescribed, participation
const romRows = CLINICAL.map((j) => {
  const p = rec.prescribed_deg[j], a = rec.achieved_deg ? rec.achieved_deg[j] : null;
  const share = p && a && p[1] - p[0] > 0.5 ? Math.round((100 * a.range_deg) / (p[1] - p[0])) : null;
  return { j, p, a, share };
});
$("#rom-table").innerHTML = `<thead><tr><th>Joint</th><th class="num">Prescribed <span class="unit">[deg]</span></th>
  <th class="num">Achieved <span class="unit">[deg]</span></th><th class="num">Of range</th></tr></thead><tbody>${
  romRows.map(({ j, p, a, share }) => `<tr><th>${CLINICAL_LABEL[j]}</th>
    <td class="num">${!p ? "–" : p[1] - p[0] >= 0.5 ? `${fmt(p[0], 0)} … ${fmt(p[1], 0)}` : `held at ${fmt(p[0], 0)}`}</td>
    <td class="num">${a ? `${fmt(a.min_deg, 1)} … ${fmt(a.max_deg, 1)}` : "–"}</td>
    <td class="num">${share == null ? "–" : `${share} %`}</td></tr>`).join("")}</tbody>`;
drawRom($("#rom-figure"), romRows);
const part = sum.participation_pct !== undefined ? sum.participation_pct : sum.participation;
$("#participation").innerHTML = part == null
  ? "<strong>Participation:</strong> not measured for this session (passive exercise: the robot moves the leg)."
  : `<strong>Participation:</strong> ${typeof part === "number" ? `${fmt(part, 1)} %`
    : Object.entries(part).filter(([k, v]) => k !== "unit" && typeof v === "number")
      .map(([k, v]) => `${esc(k.replaceAll("_", " "))} ${fmt(v, 1)} ${esc(part.unit || "%")}`).join(", ")}`;

// a therapy mode (issue 13): participation and guidance over the repetitions
if (sum.per_repetition && sum.per_repetition.length) {
  $("#participation-plot-box").hidden = false;
  const reps = sum.per_repetition;
  timePlot($("#plot-participation"), { x: reps.map((r) => r.repetition + 1), xLabel: "repetition", xDigits: 0,
    yLabel: "[%]", height: 200, xValues: (v) => fmt(v, 0), series: [
      { label: "participation [%]", data: reps.map((r) => r.participation_pct), color: COLORS.hip, points: true, digits: 0 },
      { label: "guidance [%]", data: reps.map((r) => r.guidance_pct), color: COLORS.ref, points: true, dash: [6, 4], digits: 0 }] });
}

// motion beyond the patient's assessed limits (a drive cut, a spasm): joint, degrees and when
const beyond = rec.beyond_assessed || [];
$("#beyond").hidden = !beyond.length;
$("#beyond").innerHTML = beyond.length ? `<strong>Motion beyond the assessed limits:</strong> ${beyond.map((b) =>
  `${esc(CLINICAL_LABEL[b.clinical_name] ? `${b.joint} ${b.motion}` : b.joint)} reached ${fmt(b.reached_deg, 1)}°, `
  + `${fmt(b.beyond_deg, 1)}° beyond the assessed limit of ${fmt(b.limit_deg, 0)}°${b.t == null ? "" : ` at ${fmt(b.t, 1)} s`}`).join("; ")}.`
  : "";

function drawRom(svg, rows) {
  const lo = Math.min(-20, ...rows.flatMap((r) => [r.p && r.p[0], r.a && r.a.min_deg]).filter((v) => v != null));
  const hi = Math.max(40, ...rows.flatMap((r) => [r.p && r.p[1], r.a && r.a.max_deg]).filter((v) => v != null));
  const x = (v) => 150 + ((v - lo) / (hi - lo)) * 470;
  const colour = { hip_flexion: COLORS.hip, knee_flexion: COLORS.knee, ankle_dorsiflexion: COLORS.ankle };
  let out = `<line x1="${x(0)}" x2="${x(0)}" y1="8" y2="140" stroke="#999" stroke-dasharray="3 3"/>`;
  rows.forEach(({ j, p, a }, i) => {
    const y = 20 + i * 42;
    out += `<text x="0" y="${y + 14}" font-size="13">${CLINICAL_LABEL[j]}</text>`;
    if (p) out += `<rect x="${x(p[0])}" y="${y}" width="${Math.max(1, x(p[1]) - x(p[0]))}" height="20" fill="#ddd"/>`;
    if (a) out += `<rect x="${x(a.min_deg)}" y="${y + 5}" width="${Math.max(2, x(a.max_deg) - x(a.min_deg))}" height="10" fill="${colour[j]}"/>`;
  });
  for (let v = Math.ceil(lo / 20) * 20; v <= hi; v += 20) {
    out += `<text x="${x(v)}" y="162" font-size="11" text-anchor="middle">${v}°</text>`;
  }
  svg.innerHTML = out;
}

// ---------------------------------------------------------------- pauses and stops, with their reasons
const WHAT = { paused: "Paused", stopped: "Ended by the therapist (controlled stop)" };
const what = (e) => (e.cause === "emergency_stop" ? "<strong>Emergency stop</strong>"
  : e.kind === "safety" ? "<strong>Safety stop</strong>" : WHAT[e.state] || esc(e.state || e.kind));
$("#stops").innerHTML = `<thead><tr><th>Time</th><th class="num">t <span class="unit">[s]</span></th><th>What</th><th>By</th><th>Reason / message</th></tr></thead>
  <tbody>${rec.interruptions.items.map((e) => `<tr class="${e.kind === "safety" ? "selected" : ""}"><td>${fmtDate(e.ts)}</td>
      <td class="num">${e.t == null ? "" : fmt(e.t, 1)}</td><td>${what(e)}</td>
      <td>${esc(e.by || (e.kind === "safety" ? "the safety supervisor" : "–"))}</td><td>${esc(eventText(e))}</td></tr>`).join("")
    || `<tr><td colspan="5" class="muted">No pause and no stop${s.state === "completed" ? ": the session ran to its end" : ""}.</td></tr>`}</tbody>`;

// ---------------------------------------------------------------- appendix: engineering metrics
const pj = (o, j, d = 2) => (o ? fmt(o[j], d) : "–");
const rom = sum.rom_achieved || {};
$("#engineering").innerHTML = `
  <tr><th>Controller</th><td>${esc(CONTROLLER_LABEL[rx.controller] || rx.controller)}${sp.gains ? ` (custom gains: ${esc(JSON.stringify(sp.gains))})` : " (default gains)"}</td></tr>
  <tr><th>Simulated plant</th><td>${esc(PLANT_LABEL[sp.plant] || sp.plant)}</td></tr>
  <tr><th>Control rate</th><td>${dv.control_rate_hz ? `${fmt(dv.control_rate_hz, 0)} Hz` : "continuous time"}; prescription format ${sp.spec_version || 1}</td></tr>`;
$("#summary").innerHTML = `
  <thead><tr><th>Quantity</th>${CLINICAL.map((j) => `<th class="num">${CLINICAL_LABEL[j].split(" ")[0]}</th>`).join("")}</tr></thead>
  <tbody>
  <tr><th>ROM achieved over the whole record, lead-in included <span class="unit">[deg]</span></th>${CLINICAL.map((j) => `<td class="num">${rom[j] ? `${fmt(rom[j].min_deg, 1)} … ${fmt(rom[j].max_deg, 1)}` : "–"}</td>`).join("")}</tr>
  <tr><th>RMS tracking error <span class="unit">[deg]</span></th>${JOINTS.map((j) => `<td class="num">${pj(sum.rms_error_deg, j, 3)}</td>`).join("")}</tr>
  <tr><th>Max tracking error <span class="unit">[deg]</span></th>${JOINTS.map((j) => `<td class="num">${pj(sum.max_error_deg, j, 3)}</td>`).join("")}</tr>
  <tr><th>ISE <span class="unit">[rad²·s]</span></th>${JOINTS.map((j) => `<td class="num">${fmtSig(sum.ise_rad2s && sum.ise_rad2s[j])}</td>`).join("")}</tr>
  <tr><th>Peak torque <span class="unit">[N·m]</span></th>${JOINTS.map((j) => `<td class="num">${pj(sum.peak_torque_nm, j, 1)}</td>`).join("")}</tr>
  <tr><th>RMS torque <span class="unit">[N·m]</span></th>${JOINTS.map((j) => `<td class="num">${pj(sum.rms_torque_nm, j, 1)}</td>`).join("")}</tr>
  </tbody>
  <tfoot><tr><th>Duration</th><td class="num">${fmt(sum.duration_s, 1)} s</td><th>Repetitions</th><td class="num">${sum.repetitions ?? "–"} / ${dv.cycles}</td></tr>
  <tr><th>Safety events</th><td class="num">${sum.safety_events ?? 0}</td><th>Samples</th><td class="num">${sum.samples ?? "–"}</td></tr></tfoot>`;
$("#events tbody").innerHTML = evs.items.map((e) => `<tr class="${e.kind === "safety" ? "selected" : ""}">
  <td class="num">${e.t == null ? "" : fmt(e.t, 2)}</td><td>${fmtDate(e.ts)}</td><td>${e.kind === "safety" ? "<strong>safety</strong>" : esc(e.kind)}</td>
  <td>${esc((e.cause && VOCAB.cause_labels[e.cause]) || e.cause || "")}</td><td>${esc(eventText(e))}</td></tr>`).join("") || `<tr><td colspan="5" class="muted">No events.</td></tr>`;

// ---------------------------------------------------------------- plots
const data = await get(`/sessions/${sid}/samples`, { max_points: 3000 });
$("#n-points").textContent = data.n;
const C3D_MAX_FRAMES = 65535;
if (data.total > C3D_MAX_FRAMES) {
  // C3D counts at most 65 535 frames: the link asks for every n-th sample so that the whole session fits
  const every = Math.ceil(data.total / C3D_MAX_FRAMES);
  $("#export-c3d").href = `${API}/sessions/${sid}/export.c3d?decimate=${every}`;
  $("#c3d-note").textContent = `one sample in ${every}: C3D holds at most 65 535 frames`;
}
$("#n-total").textContent = data.total;
if (!data.n) {
  for (const id of ["#plot-angles", "#plot-error", "#plot-torque"]) $(id).innerHTML = `<p class="muted">No samples recorded.</p>`;
} else {
  const [h, k, a] = columns(data.clinical_deg);
  const [hr, kr, ar] = columns(data.clinical_ref_deg);
  timePlot($("#plot-angles"), { x: data.t, yLabel: "clinical angle [deg]", height: 260, series: [
    { label: "hip", data: h, color: COLORS.hip }, { label: "hip ref", data: hr, color: COLORS.hip, dash: [6, 4], width: 1 },
    { label: "knee", data: k, color: COLORS.knee }, { label: "knee ref", data: kr, color: COLORS.knee, dash: [6, 4], width: 1 },
    { label: "ankle", data: a, color: COLORS.ankle }, { label: "ankle ref", data: ar, color: COLORS.ankle, dash: [6, 4], width: 1 }] });
  const e = columns(data.error, 180 / Math.PI);
  timePlot($("#plot-error"), { x: data.t, yLabel: "error [deg]", height: 220,
    series: JOINTS.map((j, i) => ({ label: j, data: e[i], color: COLORS[j] })) });
  const tq = columns(data.tau);
  timePlot($("#plot-torque"), { x: data.t, yLabel: "torque [N·m]", height: 220,
    series: JOINTS.map((j, i) => ({ label: j, data: tq[i], color: COLORS[j] })) });
}
document.querySelector("main").dataset.ready = "true"; // the page is filled in (the browser tests wait for it)
