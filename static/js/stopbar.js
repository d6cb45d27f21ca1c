// The stop bar of every dashboard page, and the page's supervision heartbeat.
//
// While any session is live, every page shows an emergency stop for it in its header, the third stop of the
// Tab key (skip link, brand, stop). Once a second, while the page is visible, it tells the service which of
// them this browser supervises (POST /supervision): the sessions whose live page was opened in this browser
// (remembered in localStorage, so every page of the same browser supervises them, and another therapist's
// browser does not). A supervised session whose pages have all gone quiet for REHAB_SUPERVISION_TIMEOUT_S
// (closed, hidden, or cut off) pauses, holding the leg.
//
// Keys: Esc is the stop key whatever has focus. Space stops too, except on a focused control (a button, a
// link, a field), where it does what the control does. The 3D view (another origin, in an iframe) would keep
// the keys: while a session is live, focus is taken back from it at once, so the keys reach this page (the
// mouse still turns the view). On the live page the keys stop that page's session; on any other page, every
// session the bar shows.
import { post, esc, ApiError } from "./api.js";

const BEAT_MS = 1000;
let shown = [];                 // the live sessions the bar shows: {id, patient_code, state, station, supervised}
let pageStop = null;            // the live page's own stop: {sid, fn}
let slot = null;
let sink = null;
let failures = 0;
let timeoutS = 5;

const MINE = "rehab.supervising";
function mine() { try { return new Set(JSON.parse(localStorage.getItem(MINE) || "[]")); } catch { return new Set(); } }
function keepMine(ids) { try { localStorage.setItem(MINE, JSON.stringify([...ids])); } catch { /* private mode */ } }

/** The live page's session and its own stop function (it shows the stop's outcome on the page); this browser
 * supervises that session from now on, on every page. */
export function setPageStop(sid, fn) {
  pageStop = { sid, fn };
  const m = mine();
  m.add(Number(sid));
  keepMine(m);
}

/** The live page knows its session's state before the next beat: the bar's label follows it at once (it
 * said "(paused)" for up to a second after a resume). */
let pageState = null;           // {sid, state, at}: the live page's latest word on its session
export function showPageState(sid, state) {
  pageState = { sid: Number(sid), state, at: performance.now() };
  const s = shown.find((x) => x.id === pageState.sid);
  if (s && s.state !== state) { s.state = state; render(); }
}

async function stopSession(s, source) {
  if (pageStop && pageStop.sid === s.id) return pageStop.fn(source);
  const b = slot && slot.querySelector(`button[data-id="${s.id}"]`);
  if (b) b.textContent = "STOPPING…";
  try {
    await post(`/sessions/${s.id}/emergency-stop`, { reason: `dashboard stop bar (${source})` });
    if (b) b.textContent = `STOPPED ${s.patient_code}`;
  } catch (e) {
    note(`EMERGENCY STOP OF ${s.patient_code} COULD NOT BE SENT: ${e instanceof ApiError ? e.text() : e}. `
      + "Use the robot's hardware stop now.", true);
  }
}

/** Emergency stop from the keyboard: the live page's session there, else every session the bar shows. */
function stopFromKey(source) {
  if (pageStop) return pageStop.fn(source);
  for (const s of shown) stopSession(s, source);
}

function note(text, alarm) {
  const n = slot && slot.querySelector(".stop-note");
  if (!n) return;
  n.textContent = text;
  n.hidden = !text;
  n.classList.toggle("alarm", !!alarm);
}

function render() {
  if (!slot) return;
  const keep = slot.querySelector(".stop-note");
  const buttons = shown.map((s) => `<button type="button" class="estop stop-bar" data-id="${s.id}"
      aria-keyshortcuts="Escape" title="Emergency stop of session ${s.id}${s.station ? ` on ${esc(s.station)}` : ""}: cuts the drive">
      STOP ${esc(s.patient_code)}${s.state === "paused" ? " (paused)" : ""}</button>`).join("");
  slot.innerHTML = buttons + `<span class="stop-note small" role="status" ${keep && !keep.hidden ? "" : "hidden"}>${keep ? esc(keep.textContent) : ""}</span>`;
  for (const b of slot.querySelectorAll("button.stop-bar")) {
    const s = shown.find((x) => String(x.id) === b.dataset.id);
    b.addEventListener("click", () => stopSession(s, "button"));
  }
}

async function beat() {
  if (document.visibilityState !== "visible") return;     // a hidden page supervises nothing
  const m = mine();
  const heard = shown.filter((s) => s.supervised && m.has(s.id)).map((s) => s.id);
  const sentAt = performance.now();
  try {
    const r = await post("/supervision", { sessions: heard });
    failures = 0;
    timeoutS = r.timeout_s;
    const before = shown.map((s) => `${s.id}:${s.state}`).join();
    shown = r.live;
    if (pageState && pageState.at > sentAt) {  // an answer older than what the live page said since
      for (const s of shown) if (s.id === pageState.sid) s.state = pageState.state;
    }
    const live = new Set(shown.map((s) => s.id));
    if ([...m].some((id) => !live.has(id))) keepMine(new Set([...m].filter((id) => live.has(id) || id === (pageStop && Number(pageStop.sid)))));
    if (shown.map((s) => `${s.id}:${s.state}`).join() !== before) render();
    note("", false);
    if (!heard.length && shown.some((s) => s.supervised && m.has(s.id))) setTimeout(beat, 0);   // at once, not in a second
  } catch (e) {
    failures += 1;
    if (failures >= 2 && shown.length) {
      note(`The service does not answer: supervised sessions pause within ${timeoutS} s. Use the robot's hardware stop if needed.`, true);
    }
  }
}

/** Keep the keys on this page: focus leaves the 3D view's iframe as soon as it takes it. */
function guardFocus() {
  const taken = () => {
    const a = document.activeElement;
    if (a && a.tagName === "IFRAME" && (shown.length || pageStop)) sink.focus({ preventScroll: true });
  };
  window.addEventListener("blur", () => setTimeout(taken, 0));
  document.addEventListener("focusin", taken);
}

function onKey(ev) {
  const isEsc = ev.key === "Escape";
  const isSpace = ev.key === " " || ev.code === "Space";
  if (!isEsc && !isSpace) return;
  if (!shown.length && !pageStop) return;
  const t = ev.target;
  if (isSpace && t && t !== document.body && t !== sink
      && t.closest("button, a[href], input, textarea, select, summary, [contenteditable=''], [contenteditable=true], [role=button]")) return;
  ev.preventDefault();
  stopFromKey(isEsc ? "key Escape" : "key Space");
}

/** Start the bar in the page header's #stop-slot (called by frame()). */
export function startStopBar(header) {
  slot = header.querySelector("#stop-slot");
  sink = document.createElement("span");
  sink.tabIndex = -1;
  sink.className = "focus-sink";
  sink.setAttribute("aria-hidden", "true");
  header.append(sink);
  document.addEventListener("keydown", onKey, true);
  document.addEventListener("visibilitychange", () => { if (document.visibilityState === "visible") beat(); });
  guardFocus();
  render();
  beat();
  setInterval(beat, BEAT_MS);
}
