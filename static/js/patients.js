// Patients: the list, the patient's form (height in cm, decimal commas, the treated joint), and for the chosen
// patient the treatment (last session and "Repeat last session", scheduled sessions and their cancelling,
// protocols and their next session) and the progress: range of motion across sessions against the assessed
// limits (GET /patients/{id}/progress), with a print view.
import { frame, get, post, patch, $, esc, fmt, fmtDate, parseNum, checkNumbers, params, clearErrors, showErrors,
  badge, rangeText, ApiError, CLINICAL, CLINICAL_LABEL, JOINT_LABEL, EXERCISE_LABEL, COLORS } from "./api.js";
import { timePlot } from "./plots.js";

await frame("patients");
const form = $("#patient-form");
const ROM = CLINICAL.flatMap((j) => [`${j}_min_deg`, `${j}_max_deg`]);
$("#rom-rows").innerHTML = CLINICAL.map((j) => `<tr><th scope="row">${CLINICAL_LABEL[j]}</th>
  ${["min", "max"].map((s) => `<td><div class="field" style="margin:0">
     <input id="${j}_${s}_deg" name="${j}_${s}_deg" type="text" inputmode="decimal"
            aria-label="${CLINICAL_LABEL[j]} ${s === "min" ? "minimum" : "maximum"} [deg]">
     <div class="err" data-err-for="${j}_${s}_deg"></div></div></td>`).join("")}</tr>`).join("");
/** A height typed below this many centimetres was given in metres. */
const CM_BELOW = 3;

let current = null; // the patient being edited, or null for a new one

async function loadList() {
  const q = $("#search").value.trim();
  const page = await get("/patients", { q, limit: 200 });
  const body = $("#patients-table tbody");
  body.innerHTML = page.items.map((p) => `<tr data-id="${p.id}"${current && current.id === p.id ? ' class="selected"' : ""}>
      <td><button type="button" class="linkish edit" data-id="${p.id}" aria-label="Edit patient ${esc(p.code)}">${esc(p.code)}</button></td>
      <td>${esc(p.leg_side)}</td><td>${esc(JOINT_LABEL[p.treated_joint] || "–")}</td><td class="num">${fmt(p.body_mass_kg, 1)}</td>
      <td><a href="/static/exercise.html?patient=${p.id}">Exercise</a> · <a href="/static/history.html?patient=${p.id}">Sessions</a></td></tr>`).join("")
    || `<tr><td colspan="5" class="muted">No patients${q ? ` whose code contains “${esc(q)}”` : " yet — create one"}.</td></tr>`;
  $("#list-info").textContent = `${page.total} patient${page.total === 1 ? "" : "s"}${q ? " match" : ""}.`;
  for (const b of body.querySelectorAll("button.edit")) b.addEventListener("click", () => edit(Number(b.dataset.id)));
}

function fill(p) {
  clearErrors(form);
  $("#saved").hidden = true;
  form.code.value = p ? p.code : "";
  form.code.readOnly = !!p;
  for (const r of form.querySelectorAll("input[name=leg_side]")) r.checked = r.value === (p ? p.leg_side : "right");
  form.body_mass_kg.value = p ? p.body_mass_kg : 70;
  form.height_cm.value = p ? Math.round(p.height_m * 1000) / 10 : 170;
  form.treated_joint.value = p && p.treated_joint ? p.treated_joint : "";
  for (const k of ROM) form[k].value = p ? p[k] : "";
  form.notes.value = p ? p.notes : "";
  $("#form-h").textContent = p ? `Edit patient ${p.code}` : "New patient";
  $("#save-patient").textContent = p ? "Save changes" : "Create patient";
  for (const [id, href] of [["#to-exercise", "exercise"], ["#to-history", "history"]]) {
    $(id).hidden = !p;
    if (p) $(id).href = `/static/${href}.html?patient=${p.id}`;
  }
  $("#treatment").hidden = $("#progress").hidden = !p;
}

async function edit(id) {
  current = await get(`/patients/${id}`);
  fill(current);
  history.replaceState(null, "", `?patient=${id}`);
  await loadList();
  form.body_mass_kg.focus();
  await Promise.all([loadTreatment(current), loadProgress(current)]);
}

/** The request body, or null when a field holds no number (its message is then next to it). */
function body() {
  if (!checkNumbers(form)) return null;
  const cm = parseNum(form.height_cm.value);
  if (cm !== null && cm < CM_BELOW) {
    const slot = $("[data-err-for=height_cm]");
    slot.textContent = `The height is asked in centimetres: did you mean ${fmt(cm * 100, 0)} cm?`;
    slot.closest(".field").classList.add("invalid");
    return null;
  }
  const b = {
    leg_side: form.querySelector("input[name=leg_side]:checked").value,
    body_mass_kg: parseNum(form.body_mass_kg.value),
    height_m: cm === null ? null : Math.round(cm * 10) / 1000,
    notes: form.notes.value,
    treated_joint: form.treated_joint.value || null,
  };
  for (const k of ROM) { const v = parseNum(form[k].value); if (v !== null || current) b[k] = v; }
  if (current) { for (const k of ROM) if (b[k] === null) delete b[k]; }
  else b.code = form.code.value.trim();
  return b;
}

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  clearErrors(form);
  $("#saved").hidden = true;
  const b = body();
  if (!b) return;
  try {
    const p = current ? await patch(`/patients/${current.id}`, b) : await post("/patients", b);
    const created = !current;
    current = p;
    fill(p);
    $("#saved").textContent = created ? `Patient ${p.code} created.` : `Patient ${p.code} saved.`;
    $("#saved").hidden = false;
    history.replaceState(null, "", `?patient=${p.id}`);
    await loadList();
    await Promise.all([loadTreatment(p), loadProgress(p)]);
  } catch (e) {
    showErrors(form, e, { height_m: "height_cm" });
  }
});

// ---------------------------------------------------------------- treatment: last session, scheduled, protocols
function treatError(e) {
  $("#treat-error").hidden = false;
  $("#treat-error").textContent = e instanceof ApiError ? e.text() : String(e);
}

async function loadTreatment(p) {
  $("#treat-error").hidden = true;
  const [sessions, protocols] = await Promise.all([get("/sessions", { patient_id: p.id, limit: 100 }),
    get(`/patients/${p.id}/protocols`)]);
  const rxIds = [...new Set(sessions.items.map((s) => s.prescription_id))];
  const rxs = Object.fromEntries(await Promise.all(rxIds.slice(0, 30).map(async (id) => [id, await get(`/prescriptions/${id}`)])));
  const ran = sessions.items.filter((s) => s.started_at);
  const last = ran[0];
  if (last) {
    const rx = rxs[last.prescription_id];
    $("#last-session").innerHTML = `<a href="/static/log.html?session=${last.id}">Session ${last.id}</a>, ${fmtDate(last.started_at)}:
      ${esc(rx ? `${EXERCISE_LABEL[rx.exercise_type] || rx.exercise_type}, ${rangeText(rx.spec)}` : "")} ${badge(last.state, last)}`;
    $("#repeat-last").hidden = false;
    $("#repeat-last").onclick = async () => {
      try {
        const s = await post("/sessions", { prescription_id: last.prescription_id });
        location.href = `/static/live.html?session=${s.id}`;
      } catch (e) { treatError(e); }
    };
  } else {
    $("#last-session").textContent = "No session has run yet.";
    $("#repeat-last").hidden = true;
  }
  const scheduled = sessions.items.filter((s) => s.state === "scheduled");
  $("#scheduled").innerHTML = scheduled.map((s) => {
    const rx = rxs[s.prescription_id];
    return `<li data-session="${s.id}">Session ${s.id} (${esc(rx ? EXERCISE_LABEL[rx.exercise_type] || rx.exercise_type : "")}, scheduled ${fmtDate(s.created_at)}):
      <a href="/static/live.html?session=${s.id}">open</a> · <button type="button" class="linkish cancel" data-id="${s.id}">Cancel session ${s.id}</button></li>`;
  }).join("") || `<li class="muted">None.</li>`;
  for (const b of $$cancel()) b.addEventListener("click", async () => {
    try {
      await post(`/sessions/${b.dataset.id}/stop`, { reason: "cancelled before it started" });
      await loadTreatment(p);
    } catch (e) { treatError(e); }
  });
  $("#protocols tbody").innerHTML = protocols.map((pr) => `<tr data-protocol="${pr.id}"><td>${esc(pr.name)}</td>
      <td>${esc(EXERCISE_LABEL[pr.spec.exercise_type] || pr.spec.exercise_type)}: ${esc(rangeText(pr.spec))}</td>
      <td>${pr.progression_deg ? `+${fmt(pr.progression_deg, 0)}° per completed session (${esc(pr.progression_end)} end)` : "none"}</td>
      <td class="num">${pr.completed_sessions}</td>
      <td><a class="button small" href="/static/exercise.html?patient=${p.id}&protocol=${pr.id}">Next session</a>
        <button type="button" class="linkish archive" data-id="${pr.id}">Archive</button></td></tr>`).join("")
    || `<tr><td colspan="5" class="muted">No protocol saved yet.</td></tr>`;
  for (const b of document.querySelectorAll("#protocols button.archive")) b.addEventListener("click", async () => {
    try { await patch(`/protocols/${b.dataset.id}`, { archived: true }); await loadTreatment(p); } catch (e) { treatError(e); }
  });
}
const $$cancel = () => document.querySelectorAll("#scheduled button.cancel");

// ---------------------------------------------------------------- progress: ROM across sessions vs the assessed limits
const rng = (r) => (r ? `${fmt(r[0], 0)}…${fmt(r[1], 0)}°` : "–");
const ach = (a) => (a ? `${fmt(a.min_deg, 1)}…${fmt(a.max_deg, 1)}°` : "–");

async function loadProgress(p) {
  const pr = await get(`/patients/${p.id}/progress`);
  const ss = pr.sessions;
  $("#progress-head").textContent = `Patient ${p.code} (${p.leg_side} leg) — progress printed ${fmtDate(new Date())}. Assessed limits: `
    + CLINICAL.map((j) => `${CLINICAL_LABEL[j]} ${rng([pr.assessed_limits_deg[j].min_deg, pr.assessed_limits_deg[j].max_deg])}`).join(", ") + ".";
  $("#progress-empty").hidden = ss.length > 0;
  const moved = CLINICAL.filter((j) => ss.some((s) => s.prescribed_deg[j] && s.prescribed_deg[j][1] - s.prescribed_deg[j][0] >= 0.5));
  const x = ss.map((_, i) => i + 1);
  const plots = $("#progress-plots");
  plots.innerHTML = moved.map((j) => `<div class="plot-title">${CLINICAL_LABEL[j]} <span class="unit muted">[deg] — achieved
      (solid) against the assessed limits (dashed)</span></div><div class="plot" id="prog-${j}" data-joint="${j}"></div>`).join("");
  for (const j of moved) {
    const lim = pr.assessed_limits_deg[j];
    const a = (k) => ss.map((s) => (s.achieved_deg && s.achieved_deg[j] ? s.achieved_deg[j][k] : null));
    const pres = (k) => ss.map((s) => (s.prescribed_deg[j] ? s.prescribed_deg[j][k] : null));
    timePlot($(`#prog-${j}`), {
      x, xLabel: "session", xDigits: 0, height: 220, yLabel: `${CLINICAL_LABEL[j].toLowerCase()} [deg]`, xRange: [0.5, ss.length + 0.5],
      xValues: (t) => (Number.isInteger(t) && t >= 1 && t <= ss.length ? `#${t}` : ""),
      series: [
        { label: "achieved max", data: a("max_deg"), color: COLORS[j.split("_")[0]], points: true, digits: 1 },
        { label: "achieved min", data: a("min_deg"), color: COLORS[j.split("_")[0]], width: 1.2, points: true, digits: 1 },
        { label: "prescribed max", data: pres(1), color: COLORS.ref, width: 1, dash: [2, 3], digits: 0 },
        { label: "prescribed min", data: pres(0), color: COLORS.ref, width: 1, dash: [2, 3], digits: 0 },
        { label: "assessed max", data: ss.map(() => lim.max_deg), color: "#b3141b", width: 1.2, dash: [8, 4], digits: 0 },
        { label: "assessed min", data: ss.map(() => lim.min_deg), color: "#b3141b", width: 1.2, dash: [8, 4], digits: 0 },
      ],
    });
  }
  $("#progress-table").innerHTML = ss.length ? `<thead><tr><th>#</th><th>Session</th><th>Date</th><th>Exercise</th>
      ${moved.map((j) => `<th>${CLINICAL_LABEL[j]}: prescribed / achieved</th>`).join("")}<th class="num">Repetitions</th>
      <th>Pauses, stops</th><th>Ended</th></tr></thead><tbody>${ss.map((s, i) => `<tr data-session="${s.session_id}">
      <td>${i + 1}</td><td><a href="/static/log.html?session=${s.session_id}">${s.session_id}</a></td><td>${fmtDate(s.started_at)}</td>
      <td>${esc(s.exercise)}</td>${moved.map((j) => `<td class="num">${rng(s.prescribed_deg[j])} / ${ach(s.achieved_deg && s.achieved_deg[j])}</td>`).join("")}
      <td class="num">${s.repetitions ?? "–"} / ${s.repetitions_prescribed ?? "–"}</td>
      <td>${s.interruptions.pauses} pause${s.interruptions.pauses === 1 ? "" : "s"}, ${s.interruptions.stops} stop${s.interruptions.stops === 1 ? "" : "s"}${s.interruptions.safety_trips ? `, <strong>${s.interruptions.safety_trips} safety</strong>` : ""}</td>
      <td>${badge(s.state, s)}</td></tr>`).join("")}</tbody>` : "";
}
$("#print-progress").addEventListener("click", () => window.print());

$("#search-form").addEventListener("submit", (ev) => { ev.preventDefault(); loadList(); });
$("#search").addEventListener("input", () => { clearTimeout(window._st); window._st = setTimeout(loadList, 250); });
$("#new-patient").addEventListener("click", () => { current = null; fill(null); history.replaceState(null, "", "?"); loadList(); form.code.focus(); });

const pid = Number(params().get("patient"));
if (pid) await edit(pid); else { fill(null); await loadList(); }
document.querySelector("main").dataset.ready = "true"; // the page is filled in (the browser tests wait for it)
