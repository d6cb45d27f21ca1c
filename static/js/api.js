// The REST client of the dashboard, and small helpers every page shares.
//
// Authentication is the service's HttpOnly session cookie (set by
// POST /api/v1/auth/token?cookie=true); JavaScript never sees the token.
// Requests that change data carry X-Requested-With, which the service demands
// of cookie-authenticated writes (a cross-site form cannot set it).
import { startStopBar } from "./stopbar.js";

export const API = "/api/v1";

export class ApiError extends Error {
  constructor(status, detail, body) {
    super(typeof detail === "string" ? detail : `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
    this.body = body;
  }
  /** Field errors of a 422 as [{field, msg}] (field is the last element of loc). */
  fieldErrors() {
    if (!Array.isArray(this.detail)) return [];
    return this.detail.map((e) => ({
      field: Array.isArray(e.loc) ? String(e.loc[e.loc.length - 1]) : "",
      path: Array.isArray(e.loc) ? e.loc.filter((x) => x !== "body").join(".") : "",
      msg: e.msg || String(e),
    }));
  }
  /** One readable line (the messages only: field names stay in loc and never reach the page). */
  text() {
    if (Array.isArray(this.detail)) return this.fieldErrors().map((e) => e.msg).join("; ");
    return typeof this.detail === "string" ? this.detail : this.message;
  }
}

export async function request(method, path, { json, form, query } = {}) {
  let url = path.startsWith("http") ? path : API + path;
  if (query) {
    const q = new URLSearchParams();
    for (const [k, v] of Object.entries(query)) if (v !== undefined && v !== null && v !== "") q.set(k, v);
    const s = q.toString();
    if (s) url += (url.includes("?") ? "&" : "?") + s;
  }
  const headers = { Accept: "application/json" };
  let body;
  if (method !== "GET") headers["X-Requested-With"] = "dashboard";
  if (json !== undefined) { headers["Content-Type"] = "application/json"; body = JSON.stringify(json); }
  if (form !== undefined) { body = new URLSearchParams(form); }
  let res;
  try {
    res = await fetch(url, { method, headers, body, credentials: "same-origin" });
  } catch (e) {
    throw new ApiError(0, "cannot reach the service (network error): " + e.message);
  }
  if (res.status === 204) return null;
  let data = null;
  const ct = res.headers.get("content-type") || "";
  if (ct.includes("json")) { try { data = await res.json(); } catch { data = null; } }
  else { data = await res.text(); }
  if (!res.ok) {
    if (res.status === 401 && !path.startsWith("/auth/token")) {
      const next = encodeURIComponent(location.pathname + location.search);
      location.href = `/static/login.html?next=${next}`;
      return new Promise(() => {}); // leaving the page: the caller never resumes
    }
    throw new ApiError(res.status, data && data.detail !== undefined ? data.detail : data, data);
  }
  return data;
}

export const get = (p, query) => request("GET", p, { query });
export const post = (p, json, query) => request("POST", p, { json, query });
export const patch = (p, json) => request("PATCH", p, { json });
export const put = (p, json) => request("PUT", p, { json });

// ---------------------------------------------------------------- formatting
export function fmt(v, digits = 1) {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  if (typeof v !== "number") return String(v);
  return v.toFixed(digits);
}
export function fmtSig(v, sig = 3) {
  if (v === null || v === undefined || !Number.isFinite(v)) return "–";
  if (v === 0) return "0";
  const a = Math.abs(v);
  if (a >= 1e4 || a < 1e-3) return v.toExponential(sig - 1);
  return Number(v.toPrecision(sig)).toString();
}
export function fmtTime(s) {
  if (s === null || s === undefined || !Number.isFinite(s)) return "–";
  const m = Math.floor(s / 60), r = s - 60 * m;
  return `${m}:${r.toFixed(1).padStart(4, "0")}`;
}
/** A duration for people: "45 s", "3 min 05 s", "1 h 02 min". */
export function fmtDuration(s) {
  if (s === null || s === undefined || !Number.isFinite(s)) return "–";
  const t = Math.max(0, Math.round(s));
  const h = Math.floor(t / 3600), m = Math.floor((t % 3600) / 60), r = t % 60;
  if (h) return `${h} h ${String(m).padStart(2, "0")} min`;
  return m ? `${m} min ${String(r).padStart(2, "0")} s` : `${r} s`;
}
const pad = (n, w = 2) => String(n).padStart(w, "0");
/** The one date format of the dashboard: local date and time to the second with the offset from UTC
 * ("2026-03-14 09:05:12 UTC+01:00"). */
export function fmtDate(iso) {
  if (!iso) return "–";
  const d = iso instanceof Date ? iso : new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  const off = -d.getTimezoneOffset();
  const zone = off === 0 ? "UTC" : `UTC${off > 0 ? "+" : "−"}${pad(Math.floor(Math.abs(off) / 60))}:${pad(Math.abs(off) % 60)}`;
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ${pad(d.getHours())}:${pad(d.getMinutes())}:${pad(d.getSeconds())} ${zone}`;
}
/**
 * A number typed by a person: "7,5" and "7.5" are both 7.5; empty is null; anything else NaN
 * (the forms use text inputs with inputmode=decimal: a number input drops a decimal comma).
 */
export function parseNum(v) {
  if (v === null || v === undefined) return null;
  const s = String(v).trim().replace(/\s+/g, "");
  if (s === "") return null;
  if (!/^[-+−]?(\d+([.,]\d*)?|[.,]\d+)$/.test(s)) return NaN;
  return Number(s.replace(",", ".").replace("−", "-"));
}
export const NOT_A_NUMBER = "Type a number, with a decimal point or a comma (e.g. 7,5 or 7.5)";
/**
 * Check the number fields (inputmode decimal or numeric) of a form before sending it: a field that does not
 * hold a number gets a message next to it. Returns whether all were numbers (or empty).
 */
export function checkNumbers(root) {
  let ok = true;
  for (const el of root.querySelectorAll("input[inputmode=decimal], input[inputmode=numeric]")) {
    if (el.disabled || el.closest("[hidden]")) continue;
    if (!Number.isNaN(parseNum(el.value))) continue;
    ok = false;
    const field = el.closest(".field");
    const slot = field && field.querySelector(".err");
    if (slot) slot.textContent = NOT_A_NUMBER;
    if (field) field.classList.add("invalid");
    el.setAttribute("aria-invalid", "true");
  }
  return ok;
}
/**
 * What an event says, for people: the clinical message the runner attaches to a trip (joint and motion,
 * degrees, deg/s, what happened, what to do) when there is one, else its message.
 */
export function eventText(e) {
  if (!e) return "";
  return (e.data && e.data.clinical_message) || e.clinical_message || e.message || "";
}
export function esc(s) {
  return String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}
export const $ = (sel, root = document) => root.querySelector(sel);
export const $$ = (sel, root = document) => Array.from(root.querySelectorAll(sel));
export const params = () => new URLSearchParams(location.search);

// ---------------------------------------------------------------- the product's words and colours
// One home: app/vocabulary.py, sent in GET /dashboard/config; frame() fills these objects in place before a
// page uses them (so a controller has the same colour and name on every page, in the 3D view and the figures).
export const VOCAB = {};
export const JOINTS = [];
export const CLINICAL = [];
export const CLINICAL_LABEL = {};
export const JOINT_LABEL = {};
export const MOTIONS = {};
export const CONTROLLERS = [];
export const CONTROLLER_LABEL = {};
export const EXERCISE_LABEL = {};
export const EXERCISE_JOINT = {};
export const PLANT_LABEL = {};
export const STATE_LABEL = {};
/** Colours of the joints, the controllers and the reference ("ref"). */
export const COLORS = {};

function learn(v) {
  Object.assign(VOCAB, v);
  JOINTS.splice(0, JOINTS.length, ...v.joints);
  CLINICAL.splice(0, CLINICAL.length, ...v.clinical_names);
  Object.assign(CLINICAL_LABEL, v.clinical_labels);
  Object.assign(JOINT_LABEL, v.joint_labels);
  Object.assign(MOTIONS, v.motions);
  CONTROLLERS.splice(0, CONTROLLERS.length, ...v.controllers);
  Object.assign(CONTROLLER_LABEL, v.controller_labels);
  Object.assign(EXERCISE_LABEL, v.exercise_labels);
  Object.assign(EXERCISE_JOINT, v.exercise_joint);
  Object.assign(PLANT_LABEL, v.plant_labels);
  Object.assign(STATE_LABEL, v.state_labels);
  Object.assign(COLORS, v.joint_colours, v.controller_colours, { ref: v.reference_colour });
  const root = document.documentElement.style;
  for (const [j, c] of Object.entries(v.joint_colours)) root.setProperty(`--${j}`, c);
  for (const [k, c] of Object.entries(v.controller_colours)) root.setProperty(`--${k}`, c);
}

/** The ranges of a prescription in words: "Knee flexion 10…60°" (joints held at rest are left out). */
export function rangeText(spec) {
  const r = CLINICAL.filter((j) => spec[`${j}_min_deg`] != null)
    .map((j) => `${CLINICAL_LABEL[j]} ${fmt(spec[`${j}_min_deg`], 0)}…${fmt(spec[`${j}_max_deg`], 0)}°`).join(", ");
  return r || (spec.exercise_type === "gait" ? `gait pattern at ${fmt(100 * (spec.gait_scale ?? 1), 0)} %` : "–");
}

/** A session's state as a badge; a session stopped before it ever started reads "cancelled". */
export function badge(state, session) {
  const cancelled = state === "stopped" && session && !session.started_at;
  const text = cancelled ? "cancelled" : STATE_LABEL[state] || state;
  return `<span class="badge ${esc(state)}${cancelled ? " cancelled" : ""}">${esc(text)}</span>`;
}

// ---------------------------------------------------------------- field errors
/** Clear the error messages in a form. */
export function clearErrors(root) {
  for (const el of root.querySelectorAll(".field.invalid")) el.classList.remove("invalid");
  for (const el of root.querySelectorAll(".err, .form-error")) el.textContent = "";
  for (const el of root.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
}
/**
 * Show a 422's messages next to the fields they name: an element
 * [data-err-for="<field>"] inside root holds the message; anything without
 * a place goes to root's .form-error. Returns the first field shown.
 */
export function showErrors(root, err, aliases = {}) {
  const general = root.querySelector(".form-error");
  if (!(err instanceof ApiError) || err.status !== 422 || !Array.isArray(err.detail)) {
    if (general) general.textContent = err instanceof ApiError ? err.text() : String(err);
    return null;
  }
  let first = null;
  const rest = [];
  for (const e of err.fieldErrors()) {
    const name = aliases[e.path] || aliases[e.field] || e.field;
    const top = e.path.split(".")[0];
    const slot = [e.path, name, top].map((n) => n && root.querySelector(`[data-err-for="${CSS.escape(n)}"]`)).find(Boolean);
    if (!slot) { rest.push(e.msg); continue; }
    slot.textContent = slot.textContent ? slot.textContent + " " + e.msg : e.msg;
    const field = slot.closest(".field");
    if (field) field.classList.add("invalid");
    const input = field && field.querySelector("input, select");
    if (input) input.setAttribute("aria-invalid", "true");
    if (!first) first = slot;
  }
  if (general && rest.length) general.textContent = rest.join("; ");
  if (first) first.scrollIntoView({ block: "center" });
  return first;
}

// ---------------------------------------------------------------- page frame
const NAV = [
  ["patients", "/static/patients.html", "Patients"],
  ["exercise", "/static/exercise.html", "Exercise"],
  ["live", "/static/live.html", "Live session"],
  ["history", "/static/history.html", "History"],
  ["compare", "/static/compare.html", "Compare controllers"],
];

let _me = null;
/** Render the header; redirect to the login page if not logged in. Returns the user. */
export async function frame(current) {
  const header = document.createElement("header");
  header.className = "top";
  // (#stop-slot: the place of the stop bar of a live session, first after the skip link and the brand)
  header.innerHTML = `<a class="skip" href="#main">Skip to content</a>
    <a class="brand" href="/static/patients.html">Rehab robot</a>
    <div class="stop-slot" id="stop-slot"></div>
    <nav aria-label="Main">${NAV.map(([k, href, label]) =>
      `<a href="${href}"${k === current ? ' aria-current="page"' : ""}>${label}</a>`).join("")}</nav>
    <div class="who"><span id="who-name"></span><button type="button" id="logout">Log out</button></div>`;
  document.body.prepend(header);
  header.querySelector("#logout").addEventListener("click", logout);
  _me = await get("/auth/me");
  startStopBar(header);
  header.querySelector("#who-name").textContent = `Signed in as ${_me.username}`;
  learn((await config()).vocabulary);
  return _me;
}

export async function logout() {
  try { await request("POST", "/auth/logout"); } catch { /* already logged out */ }
  location.href = "/static/login.html?bye=1";
}

let _config = null;
export async function config() {
  if (!_config) _config = await get("/dashboard/config");
  return _config;
}

/** The viewer's base URL (same host name as this page, the viewer's port). */
export function viewerUrl(cfg, which = "live") {
  const v = cfg.viewer;
  const port = which === "demo" && v.demo_port ? v.demo_port : v.port;
  const path = which === "demo" ? v.demo_path : v.live_path;
  return `${location.protocol}//${location.hostname}:${port}${path || "/"}`;
}

/**
 * How this browser draws WebGL: "none" (no WebGL), "software" (a CPU rasteriser: SwiftShader, llvmpipe,
 * softpipe, Microsoft's Basic Render Driver) or "hardware". Asked once, from a throw-away context.
 */
let _webgl;
export function webglRenderer() {
  if (_webgl) return _webgl;
  let name = "";
  try {
    const gl = document.createElement("canvas").getContext("webgl2") || document.createElement("canvas").getContext("webgl");
    if (gl) {
      const info = gl.getExtension("WEBGL_debug_renderer_info");
      name = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER) || "");
      const lose = gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
    } else name = null;
  } catch { name = null; }
  const kind = name === null ? "none" : /swiftshader|llvmpipe|softpipe|software|basic render/i.test(name) ? "software" : "hardware";
  _webgl = { kind, name: name || "" };
  return _webgl;
}

/**
 * Embed the viser viewer in `container` if it answers; otherwise explain why not.
 * A no-cors fetch resolves (opaque) when something listens and rejects when not.
 *
 * The viewer's iframe is the same site as the dashboard (another port), so Chromium runs it on the page's
 * own thread. Drawn in software (no GPU) its rendering takes that thread: measured in headless Chromium with
 * SwiftShader, the comparison page's 100 ms timer fired every 530 ms (p95) with the view embedded, against
 * 100 ms without, and the stop bar's supervision beat and key handler wait as long. So where WebGL is drawn
 * in software the view is not embedded: the page offers it in its own tab (rel=noopener, so another
 * renderer), and *Embed here anyway* is remembered on the device (localStorage "rehab.viewer" = "embed").
 * The therapist can also switch the view off ("off"): its panel (the closest .panel) then shrinks to one
 * line (class viewer-off) and the page's other panels take the width.
 */
export async function embedViewer(container, cfg, which, title, query = "") {
  const url = viewerUrl(cfg, which) + query;
  const choice = localStorage.getItem("rehab.viewer");
  const gl = webglRenderer();
  const off = choice === "off";
  const separate = !off && choice !== "embed" && gl.kind === "software";
  const panel = container.closest(".panel");
  if (panel) panel.classList.toggle("viewer-off", off);
  const toggle = `<button type="button" class="small viewer-toggle">${off ? "Show 3D view" : "Hide 3D view"}</button>`;
  const wire = () => {
    const b = container.querySelector(".viewer-toggle");
    if (b) b.addEventListener("click", () => {
      localStorage.setItem("rehab.viewer", off ? "on" : "off");
      embedViewer(container, cfg, which, title, query);
    });
    const here = container.querySelector(".viewer-embed");
    if (here) here.addEventListener("click", () => {
      localStorage.setItem("rehab.viewer", "embed");
      embedViewer(container, cfg, which, title, query);
    });
  };
  if (off) {
    container.innerHTML = `<div class="viewer-hidden inline small muted" role="note">3D view hidden on this device. ${toggle}</div>`;
    return wire();
  }
  const ownTab = `<a class="viewer-tab" href="${esc(url)}" target="_blank" rel="noopener">Open the 3D view in its own tab</a>`;
  const missing = (why) => {
    container.innerHTML = `<div class="viewer-missing" role="note"><div><strong>3D view not shown.</strong><br>${esc(why)}<br>
      <span class="small">Viewer address: <code>${esc(url)}</code>. Everything else on this page works without it.</span></div></div>`;
  };
  if (!cfg.viewer.enabled) return missing("The service runs without the viewer (--no-viewer).");
  if (gl.kind === "none") return missing("This browser cannot draw 3D (WebGL is off or missing).");
  try {
    const ctl = new AbortController();
    const timer = setTimeout(() => ctl.abort(), 4000);
    await fetch(url, { mode: "no-cors", signal: ctl.signal, cache: "no-store" });
    clearTimeout(timer);
  } catch {
    return missing("The viewer does not answer.");
  }
  if (separate) {
    if (panel) panel.classList.add("viewer-off");
    container.innerHTML = `<div class="viewer-separate inline small muted" role="note"><span>${ownTab}: this device draws 3D
      in software, which would slow this page and its stop button.</span> <button type="button" class="small viewer-embed">Embed here anyway</button></div>`;
    return wire();
  }
  container.innerHTML = `<iframe class="viewer-frame" title="${esc(title)}" src="${esc(url)}" allow="fullscreen"></iframe>
    <div class="inline small muted" style="justify-content:space-between;margin-top:.3rem">
      <span>3D view served by the viewer on port ${esc(cfg.viewer.port)}. <a class="viewer-tab" href="${esc(url)}" target="_blank" rel="noopener">Open in its own tab</a>.</span>${toggle}</div>`;
  wire();
}
