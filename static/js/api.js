// The REST client of the dashboard, and small helpers every page shares.
//
// Authentication is the service's HttpOnly session cookie (set by
// POST /api/v1/auth/token?cookie=true); JavaScript never sees the token.
// Requests that change data carry X-Requested-With, which the service demands
// of cookie-authenticated writes (a cross-site form cannot set it).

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
  /** One readable line. */
  text() {
    if (Array.isArray(this.detail)) return this.fieldErrors().map((e) => `${e.path}: ${e.msg}`).join("; ");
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
export function fmtDate(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return iso;
  return d.toLocaleString(undefined, { year: "numeric", month: "short", day: "2-digit", hour: "2-digit", minute: "2-digit" });
}
export function esc(s) {
  return String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}
export const $ = (sel, root = document) => root.querySelector(sel);
export const $$ = (sel, root = document) => Array.from(root.querySelectorAll(sel));
export const params = () => new URLSearchParams(location.search);

export const JOINTS = ["hip", "knee", "ankle"];
export const CLINICAL = ["hip_flexion", "knee_flexion", "ankle_dorsiflexion"];
export const CLINICAL_LABEL = { hip_flexion: "Hip flexion", knee_flexion: "Knee flexion", ankle_dorsiflexion: "Ankle dorsiflexion" };
export const CONTROLLER_LABEL = { cgpd: "CGPD", idpd: "IDPD", fuzzy: "Adaptive fuzzy" };
export const EXERCISE_LABEL = { hip_rom: "Hip ROM", knee_rom: "Knee ROM", ankle_rom: "Ankle ROM", combined: "Combined cycle", gait: "Gait-like" };

export function badge(state) {
  return `<span class="badge ${esc(state)}">${esc(state)}</span>`;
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
    if (!slot) { rest.push(`${e.path}: ${e.msg}`); continue; }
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
  header.innerHTML = `<a class="skip" href="#main">Skip to content</a>
    <a class="brand" href="/static/patients.html">Rehab robot</a>
    <nav aria-label="Main">${NAV.map(([k, href, label]) =>
      `<a href="${href}"${k === current ? ' aria-current="page"' : ""}>${label}</a>`).join("")}</nav>
    <div class="who"><span id="who-name"></span><button type="button" id="logout">Log out</button></div>`;
  document.body.prepend(header);
  header.querySelector("#logout").addEventListener("click", logout);
  _me = await get("/auth/me");
  header.querySelector("#who-name").textContent = `Signed in as ${_me.username}`;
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
 * Embed the viser viewer in `container` if it answers; otherwise explain why not.
 * A no-cors fetch resolves (opaque) when something listens and rejects when not.
 * The therapist can switch the 3D view off (remembered in localStorage): it
 * renders continuously and costs a weak tablet's CPU; everything else on the
 * page works without it.
 */
export async function embedViewer(container, cfg, which, title, query = "") {
  const url = viewerUrl(cfg, which) + query;
  const off = localStorage.getItem("rehab.viewer") === "off";
  const toggle = `<button type="button" class="small viewer-toggle">${off ? "Show 3D view" : "Hide 3D view"}</button>`;
  const wire = () => {
    const b = container.querySelector(".viewer-toggle");
    if (b) b.addEventListener("click", () => {
      localStorage.setItem("rehab.viewer", off ? "on" : "off");
      embedViewer(container, cfg, which, title, query);
    });
  };
  const missing = (why) => {
    container.innerHTML = `<div class="viewer-missing" role="note"><div><strong>3D view not shown.</strong><br>${esc(why)}<br>
      <span class="small">Viewer address: <code>${esc(url)}</code>. Everything else on this page works without it.</span>
      <div style="margin-top:.5rem">${off ? toggle : ""}</div></div></div>`;
    wire();
  };
  if (!cfg.viewer.enabled) return missing("The service runs without the viewer (--no-viewer).");
  if (off) return missing("You switched the 3D view off on this device.");
  try {
    const ctl = new AbortController();
    const timer = setTimeout(() => ctl.abort(), 4000);
    await fetch(url, { mode: "no-cors", signal: ctl.signal, cache: "no-store" });
    clearTimeout(timer);
  } catch {
    return missing("The viewer does not answer.");
  }
  container.innerHTML = `<iframe class="viewer-frame" title="${esc(title)}" src="${esc(url)}" allow="fullscreen"></iframe>
    <div class="inline small muted" style="justify-content:space-between;margin-top:.3rem">
      <span>3D view served by the viewer on port ${esc(cfg.viewer.port)}. <a href="${esc(url)}" target="_blank" rel="noopener">Open in its own tab</a>.</span>${toggle}</div>`;
  wire();
}
