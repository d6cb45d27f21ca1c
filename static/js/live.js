// Live session: the embedded viser view, live numbers from the telemetry
// WebSocket, pause / resume / stop, and the emergency stop (button, Esc, Space).
//
// The emergency stop goes over plain HTTP (POST .../emergency-stop), never over
// the telemetry socket, so it still works while the live stream is down. If the
// request itself fails, the page says so loudly and the button stays armed.
import { frame, get, post, config, embedViewer, $, esc, fmt, fmtTime, fmtDate, fmtDuration, params, badge, eventText,
  parseNum, checkNumbers, ApiError, clearErrors, showErrors, CONTROLLER_LABEL, EXERCISE_LABEL, JOINTS, PLANT_LABEL, STATE_LABEL, rangeText, VOCAB } from "./api.js";
import { RollingPlot, COLORS } from "./plots.js";
import { setPageStop, showPageState } from "./stopbar.js";

await frame("live");
const cfg = await config();
const sid = Number(params().get("session"));
const LIVE = new Set(VOCAB.live_states);
const FINAL = new Set(VOCAB.final_states);

// ---------------------------------------------------------------- no session chosen: a picker
if (!sid) {
  $("#picker").hidden = false;
  $("#estop").disabled = true;
  const page = await get("/sessions", { limit: 30 });
  const pats = Object.fromEntries((await get("/patients", { limit: 500 })).items.map((p) => [p.id, p.code]));
  $("#picker-table tbody").innerHTML = page.items.map((s) => `<tr><td><a href="?session=${s.id}">Session ${s.id}</a></td>
      <td>${esc(pats[s.patient_id] || s.patient_id)}</td><td>${badge(s.state, s)}</td><td>${fmtDate(s.created_at)}</td></tr>`).join("")
    || `<tr><td colspan="4" class="muted">No sessions yet.</td></tr>`;
  throw new Error("no session chosen"); // stop this module here (nothing else to set up)
}

$("#session-view").hidden = false;
$("#state-wrap").hidden = false;
$("#btn-log").href = `/static/log.html?session=${sid}`;
let session = await get(`/sessions/${sid}`);
const rx = await get(`/prescriptions/${session.prescription_id}`);
const pat = await get(`/patients/${session.patient_id}`);
$("#title").textContent = `Session ${sid} · ${pat.code} (${pat.leg_side} leg)`;
document.title = `Session ${sid} · Live · Rehab robot dashboard`;
// the plan in clinical words; the controller, the plant and the safety trip limits are engineering details
const dv = rx.derived;
const warm = dv.warmup_cycles ? ` after ${dv.warmup_cycles} warm-up cycle${dv.warmup_cycles === 1 ? "" : "s"}` : "";
$("#plan").textContent = `${EXERCISE_LABEL[rx.exercise_type] || rx.exercise_type}: ${rangeText(rx.spec)}; ${dv.cycles} repetitions of `
  + `${fmt(dv.period_s, 1)} s${warm}, ${fmtDuration(dv.duration_s)} planned. Speed limit ${fmt(dv.speed_limit_deg_s, 0)} °/s.`;
const sf = dv.safety || {};
const deg = (r) => (r * 180) / Math.PI;
const mode = rx.spec.mode && rx.spec.mode !== "passive" ? rx.spec.mode : null;
const held = (dv.therapy && dv.therapy.held_joints) || [];
// the joints with a tracking-error limit (none where the patient moves the leg himself: resistive, transparent)
const tracked = JOINTS.filter((j, i) => sf.e_max && sf.e_max[i] !== null);
const trackingText = !sf.e_max ? "" : tracked.length === 3
  ? `a tracking error of ${fmt(deg(Math.max(...sf.e_max)), 0)}°.`
  : tracked.length ? `a tracking error of ${fmt(deg(Math.max(...sf.e_max.filter((v) => v !== null))), 0)}° at the ${tracked.join(" and ")}
    (the robot holds ${tracked.length === 1 ? "it" : "them"}; the patient moves the others, and his distance from the plan is measured, not a fault).`
  : "no tracking-error limit (the patient moves the leg himself; his distance from the plan is measured, not a fault).";
$("#engineering-text").innerHTML = (mode
  ? `Therapy mode ${esc(VOCAB.mode_labels[mode])}: ${esc((dv.therapy && dv.therapy.law) || "")}${held.length
    ? `; the robot holds the ${esc(held.join(" and "))} at the plan` : ""}`
  : `Controller ${esc(CONTROLLER_LABEL[rx.controller] || rx.controller)}${rx.spec.gains ? " (custom gains)" : ""}`)
  + `; simulated plant: ${esc(PLANT_LABEL[rx.spec.plant] || rx.spec.plant)}.`
  + (sf.rom_deg ? `<br>The safety supervisor trips beyond: range ${JOINTS.map((j, i) =>
    `${j} ${fmt(sf.rom_deg[i][0], 0)}…${fmt(sf.rom_deg[i][1], 0)}°`).join(", ")} (${VOCAB.patient_moves_modes.includes(mode)
    ? "the patient's assessed range where he moves the leg, the prescribed range with a margin elsewhere"
    : "the prescribed range with a margin"});
    a joint speed of ${fmt(deg(Math.max(...sf.qd_max)), 0)} °/s (${VOCAB.velocity_trip_factor} × the speed limit); a torque of ${fmt(Math.max(...sf.tau_max), 0)} N·m;
    ${trackingText}` : "");
embedViewer($("#viewer"), cfg, "live", `3D view of session ${sid}`, `?session=${sid}`);

const rolling = new RollingPlot($("#rolling"), {
  yLabel: "clinical angle [deg]", height: 210, window: 10,
  series: [
    { label: "hip", color: COLORS.hip }, { label: "hip ref", color: COLORS.hip, dash: [6, 4], width: 1 },
    { label: "knee", color: COLORS.knee }, { label: "knee ref", color: COLORS.knee, dash: [6, 4], width: 1 },
    { label: "ankle", color: COLORS.ankle }, { label: "ankle ref", color: COLORS.ankle, dash: [6, 4], width: 1 },
  ],
});

// ---------------------------------------------------------------- state display
let lastState = null;      // last telemetry "state" message
let lastStateAt = 0;       // performance.now() of it
let socketOpen = false;

function showSession(s) {
  session = s;
  const state = s.state;
  $("#state-badge").innerHTML = badge(state);
  showPageState(s.id, state);
  $("#kpi-state").textContent = STATE_LABEL[state] || state;
  $("#btn-start").hidden = state !== "scheduled";
  $("#btn-cancel").hidden = state !== "scheduled";
  $("#btn-pause").hidden = state !== "running";
  $("#btn-resume").hidden = state !== "paused";
  $("#btn-stop").hidden = !LIVE.has(state);
  $("#btn-reset").hidden = !s.estop_latched;
  $("#disturb-box").hidden = !LIVE.has(state);
  const eb = $("#estop-banner");
  if (s.estop_latched) {
    eb.hidden = false;
    eb.textContent = `EMERGENCY STOP LATCHED — the drive is cut${s.end_reason ? ` (${s.end_reason})` : ""}. Check the patient, then reset the stop before any new session of this patient.`;
    $("#estop").classList.add("latched");
    $("#estop").textContent = "EMERGENCY STOP (latched)";
  } else {
    eb.hidden = true;
    $("#estop").classList.remove("latched");
    $("#estop").textContent = "EMERGENCY STOP";
  }
  showEnd(s);
  if (s.live) showProgress(s.live.exercise_t, s.live.repetitions, s.live.cycles);
  else if (FINAL.has(state)) showProgress(lastState ? lastState.exercise_t : s.sim_t, null, rx.derived.cycles);
}

/**
 * How a session ended, in the page's banner: a completed session and a therapist's controlled stop (or a
 * cancelled one) are normal ends, calm grey; a safety stop is red; an interruption (the service stopped) amber.
 */
function showEnd(s) {
  const b = $("#trip-banner");
  if (!FINAL.has(s.state) || s.estop_latched) { if (!FINAL.has(s.state)) b.hidden = true; return; }
  const reason = s.end_reason || "";
  const text = {
    completed: () => `Session completed: ${reason.replace(/^completed /, "") || "every repetition done"}.`,
    stopped: () => (s.started_at ? `Session ended by the therapist (controlled stop)${reason.includes(":") ? ` — ${reason.split(":").slice(1).join(":").trim()}` : ""}.`
      : "Session cancelled before it started."),
    aborted: () => `SAFETY STOP: ${reason || "the safety supervisor stopped the session"}`,
    interrupted: () => `Session interrupted: ${reason || "the service stopped"}.`,
  }[s.state];
  b.hidden = false;
  b.className = `banner ${s.state === "aborted" ? "bad" : s.state === "interrupted" ? "warn" : "ended"}`;
  b.setAttribute("role", s.state === "aborted" ? "alert" : "status");
  if (s.state !== "aborted" || !b.dataset.trip) b.innerHTML = `${esc(text ? text() : `Session ${s.state}.`)}
    <a href="/static/log.html?session=${sid}">The session log</a> has the full record.`;
  if (!finalReps) {
    finalReps = true;   // the repetitions done, from the stored summary (the live status is gone)
    get(`/sessions/${sid}/summary`).then((sm) => { if (sm.repetitions != null) $("#kpi-reps").textContent = `${sm.repetitions} / ${dv.cycles}`; })
      .catch(() => {});
  }
}
let finalReps = false;

/** Elapsed and remaining exercise time, and where the exercise is: moving to the start, warm-up, repetitions. */
function showProgress(t, reps, cycles) {
  $("#kpi-elapsed").textContent = fmtTime(t);
  const left = Number.isFinite(t) ? Math.max(0, dv.duration_s - t) : null;
  $("#kpi-remaining").textContent = FINAL.has(session.state) ? "–" : fmtTime(left ?? dv.duration_s);
  if (reps !== null && reps !== undefined) $("#kpi-reps").textContent = `${reps} / ${cycles}`;
  else if (!FINAL.has(session.state)) $("#kpi-reps").textContent = `– / ${cycles}`;
  const start = dv.lead_in_s || 0, warmEnd = start + (dv.warmup_s || 0);
  let phase = "";
  if (Number.isFinite(t) && !FINAL.has(session.state)) {
    if (t < start) phase = "moving to the start of the range";
    else if (t < warmEnd) phase = `warm-up ${Math.min(dv.warmup_cycles, Math.floor((t - start) / dv.period_s) + 1)} of ${dv.warmup_cycles}`;
  }
  $("#kpi-phase").textContent = phase;
}

function showState(m) {
  lastState = m;
  lastStateAt = performance.now();
  const c = m.clinical_deg || [], r = m.clinical_ref_deg || [], tau = m.tau || [];
  for (let j = 0; j < 3; j++) {
    const row = $(`#live-table tr[data-j="${j}"]`);
    row.querySelector(".ang").textContent = fmt(c[j], 1);
    row.querySelector(".ref").textContent = fmt(r[j], 1);
    row.querySelector(".err").textContent = c[j] == null || r[j] == null ? "–" : fmt(r[j] - c[j], 2);
    row.querySelector(".tau").textContent = fmt(tau[j], 1);
  }
  showProgress(m.exercise_t, m.repetitions, m.cycles);
  const MODE = { stopping: "stopping (controlled)", halted: "drive cut" };
  if (MODE[m.state]) $("#kpi-state").textContent = MODE[m.state];
  if (Number.isFinite(m.t)) rolling.push(m.t, [c[0], r[0], c[1], r[1], c[2], r[2]]);
  if (m.interaction_nm) showInteraction(m);
}

// ---------------------------------------------------------------- therapy mode (issue 13)
const therapy = mode;
if (therapy) {
  $("#therapy").hidden = false;
  $("#therapy-mode").textContent = VOCAB.mode_labels[therapy];
  $("#therapy-explanation").textContent = VOCAB.mode_explanations[therapy];
  // a guidance only where the mode has one (VOCAB.guided_modes): the tile and the slider
  const guided = VOCAB.guided_modes.includes(therapy);
  $("#live-guidance").hidden = !guided;
  $("#kpi-guidance").closest(".kpi").hidden = !guided;
}
function showInteraction(m) {
  for (let j = 0; j < 3; j++) {
    const row = $(`#interaction-table tr[data-j="${j}"]`);
    row.querySelector(".int").textContent = fmt(m.interaction_nm[j], 1);
    row.querySelector(".pat").textContent = fmt(m.patient_nm[j], 1);
  }
  $("#kpi-participation").textContent = m.participation_pct == null ? "–" : fmt(m.participation_pct, 0);
  $("#participation-gauge").value = m.participation_pct ?? 0;
  $("#kpi-guidance").textContent = fmt(m.guidance_pct, 0);
}
$("#guidance-live").addEventListener("input", (ev) => { $("#guidance-live-out").value = ev.target.value; });
$("#btn-guidance").addEventListener("click", async () => {
  const box = $("#live-guidance");
  clearErrors(box);
  try {
    const s = await post(`/sessions/${session.id}/guidance`, { guidance_pct: Number($("#guidance-live").value) });
    if (s.live && s.live.guidance_pct != null) $("#kpi-guidance").textContent = fmt(s.live.guidance_pct, 0);
  } catch (e) {
    showErrors(box, e);
  }
});

// data age and the staleness warning
setInterval(() => {
  const age = lastStateAt ? (performance.now() - lastStateAt) / 1000 : null;
  $("#kpi-age").textContent = FINAL.has(session.state) ? "ended" : age === null ? "–" : age < 10 ? age.toFixed(1) : ">10";
  const stale = LIVE.has(session.state) && (!socketOpen || age === null || age > 1.5);
  $("#now-panel").classList.toggle("stale", stale);
  if (socketOpen && LIVE.has(session.state) && age !== null && age > 1.5) {
    setConn("warn", `No live data for ${age.toFixed(0)} s — the numbers shown are stale. The emergency stop still works.`);
  } else if (socketOpen && LIVE.has(session.state)) {
    setConn("ok", "Live: telemetry connected.");
  }
}, 250);

function setConn(kind, text) {
  const b = $("#conn-banner");
  // once the session has ended, its end banner says how (and points to the log): no second banner
  b.hidden = kind === "ended";
  b.className = `banner ${kind}`;
  b.textContent = text;
}

// ---------------------------------------------------------------- events (REST is the record; WS triggers a refresh)
let evTimer = null;
async function loadEvents() {
  try {
    const page = await get(`/sessions/${sid}/events`, { limit: 1000 });
    $("#events").innerHTML = page.items.slice().reverse().map((e) => `<li class="${esc(e.kind)}">
      <span class="t">${e.t == null ? "" : `t = ${fmt(e.t, 2)} s`}</span>${e.kind === "safety" ? "<strong>SAFETY</strong> " : ""}${esc(eventText(e))}
      ${e.cause ? `<span class="small muted">(${esc(VOCAB.cause_labels[e.cause] || e.cause)})</span>` : ""}</li>`).join("") || `<li class="muted">No events yet.</li>`;
  } catch { /* shown by the connection banner */ }
}
function refreshSoon() { clearTimeout(evTimer); evTimer = setTimeout(async () => { await loadEvents(); await refreshSession(); }, 250); }
async function refreshSession() {
  try { showSession(await get(`/sessions/${sid}`)); } catch { /* keep the last known */ }
}

// ---------------------------------------------------------------- telemetry socket with reconnection
let ws = null;
let retry = 0;
function connect() {
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/v1/sessions/${sid}/telemetry?rate_hz=20`;
  ws = new WebSocket(url);
  ws.onopen = () => { socketOpen = true; retry = 0; setConn("ok", "Live: telemetry connected."); loadEvents(); };
  ws.onmessage = (ev) => {
    let m;
    try { m = JSON.parse(ev.data); } catch { return; }
    if (m.type === "state") showState(m);
    else if (m.type === "hello") showSession({ ...session, ...m.session });
    else if (m.type === "event") {
      if (m.kind === "safety") {
        const b = $("#trip-banner");
        b.hidden = false;
        b.className = "banner bad";
        b.dataset.trip = "1";
        b.textContent = `SAFETY: ${eventText(m)}`;
      }
      refreshSoon();
    } else if (m.type === "status") refreshSoon();
  };
  ws.onclose = (ev) => {
    socketOpen = false;
    if (ev.code === 1000 || FINAL.has(session.state)) {
      refreshSession().then(() => {
        setConn(FINAL.has(session.state) ? "ended" : "warn", FINAL.has(session.state)
          ? `Session ${STATE_LABEL[session.state] || session.state}. The live stream has closed; see the session log for the full record.`
          : "The live stream closed.");
      });
      loadEvents();
      if (!FINAL.has(session.state) && session.state !== "scheduled") scheduleReconnect();
      return;
    }
    // the service accepts, then closes with 1008 and says why (login expired, another site's page, unknown session)
    if (ev.code === 1008) {
      setConn("bad", `The live stream was refused (${ev.reason || "not logged in"}). Log in again; if this persists, open the dashboard from the service's own address.`);
      return;
    }
    scheduleReconnect();
  };
}
function scheduleReconnect() {
  retry++;
  const wait = Math.min(5, 0.5 * 2 ** (retry - 1));
  setConn("bad", `CONNECTION LOST to the robot service — live numbers are stale and may be wrong. Reconnecting in ${wait.toFixed(1)} s (attempt ${retry})… `
    + "The emergency stop button still sends its command; if the service is unreachable, use the robot's hardware stop.");
  setTimeout(async () => {
    await refreshSession();
    if (!FINAL.has(session.state)) connect();
    else setConn("ended", `Session ${STATE_LABEL[session.state] || session.state}.`);
  }, wait * 1000);
}

// ---------------------------------------------------------------- commands
async function act(path, label, body = {}) {
  const box = $("#action-error");
  box.hidden = true;
  try {
    showSession(await post(`/sessions/${sid}/${path}`, body));
    refreshSoon();
    return true;
  } catch (e) {
    box.hidden = false;
    box.className = "banner warn";
    const text = e instanceof ApiError ? e.text() : String(e);
    const latched = /latched on session (\d+)/.exec(text);
    box.innerHTML = `${esc(label)} failed: ${esc(text)}` + (latched
      ? ` <a href="/static/live.html?session=${latched[1]}">Open session ${latched[1]} to check the patient and reset its emergency stop.</a>` : "");
    return false;
  }
}
// with several robots (stations) running, the therapist says which one the patient is on
async function offerStations() {
  if (session.state !== "scheduled") return;
  try {
    const robots = (await get("/stations")).filter((p) => p.roles.includes("station"));
    $("#station").innerHTML = `<option value="">Choose the robot…</option>` + robots.map((r) =>
      `<option value="${esc(r.name)}">${esc(r.name)} (${r.live_sessions || 0} live${
        r.runners && r.runners !== "ready" ? `, ${esc(r.runners === "preparing" ? "not ready yet" : r.runners)}` : ""
      })</option>`).join("");
    $("#station-field").hidden = robots.length < 2;
  } catch { $("#station-field").hidden = true; }
}
$("#btn-start").addEventListener("click", async () => {
  const station = $("#station-field").hidden ? "" : $("#station").value;
  if (!$("#station-field").hidden && !station) {
    const box = $("#action-error");
    box.hidden = false;
    box.className = "banner warn";
    box.textContent = "Several robots are running: choose the one the patient is on.";
    return;
  }
  if (await act("start", "Start", station ? { station } : {})) { $("#station-field").hidden = true; if (!socketOpen) connect(); }
});
$("#btn-cancel").addEventListener("click", async () => {
  const box = $("#action-error");
  box.hidden = true;
  try {
    showSession(await post(`/sessions/${sid}/stop`, { reason: "cancelled before it started" }));
    refreshSoon();
  } catch (e) {
    box.hidden = false;
    box.className = "banner warn";
    box.textContent = `Cancel failed: ${e instanceof ApiError ? e.text() : e}`;
  }
});
$("#btn-pause").addEventListener("click", () => act("pause", "Pause"));
$("#btn-resume").addEventListener("click", () => act("resume", "Resume"));
$("#btn-stop").addEventListener("click", () => act("stop", "Stop"));
$("#btn-reset").addEventListener("click", () => act("reset", "Reset of the emergency stop"));

$("#disturb-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = $("#disturb-form");
  clearErrors(f);
  if (!checkNumbers(f)) return;
  try {
    await post(`/sessions/${sid}/disturbance`, { joint: $("#d-joint").value, magnitude_nm: parseNum($("#d-mag").value),
      duration_s: parseNum($("#d-dur").value) });
    refreshSoon();
  } catch (e) { showErrors(f, e); }
});

let estopBusy = false;
async function emergencyStop(source) {
  if (estopBusy) return;
  estopBusy = true;
  const btn = $("#estop");
  btn.textContent = "STOPPING…";
  const box = $("#action-error");
  try {
    const s = await post(`/sessions/${sid}/emergency-stop`, { reason: `dashboard ${source}` });
    box.hidden = true;
    showSession(s);
    refreshSoon();
  } catch (e) {
    box.hidden = false;
    if (e instanceof ApiError && e.status === 409) {
      box.className = "banner warn";
      box.textContent = `Emergency stop: ${e.text()} (nothing is moving in this session).`;
    } else {
      box.className = "banner bad";
      box.textContent = `EMERGENCY STOP COULD NOT BE SENT: ${e instanceof ApiError ? e.text() : e}. Use the robot's hardware stop now. Press again to retry.`;
    }
    showSession(session);
  } finally {
    estopBusy = false;
  }
}
$("#estop").addEventListener("click", () => emergencyStop("button"));
// Esc (and Space off a focused control) stop this page's session, wherever the focus is (static/js/stopbar.js)
setPageStop(sid, emergencyStop);

// ---------------------------------------------------------------- go
showSession(session);
await offerStations();
await loadEvents();
if (session.state === "scheduled") setConn("info", "Scheduled: press “Start session” to begin. Telemetry connects when it runs.");
if (session.state !== "scheduled" && !FINAL.has(session.state)) connect();
else if (FINAL.has(session.state)) setConn("ended", `Session ${STATE_LABEL[session.state] || session.state}. See the session log for the full record.`);
