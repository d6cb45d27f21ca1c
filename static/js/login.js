import { request, ApiError, $, params } from "./api.js";

if (params().get("bye")) $("#bye").hidden = false;

$("#login-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const err = $("#login-error");
  err.textContent = "";
  const username = $("#username").value.trim();
  const password = $("#password").value;
  if (!username || !password) { err.textContent = "Enter your username and password."; return; }
  $("#login-submit").disabled = true;
  try {
    await request("POST", "/auth/token", { form: { username, password }, query: { cookie: "true" } });
    let next = params().get("next") || "/static/patients.html";
    if (!next.startsWith("/static/") || next.startsWith("/static/login")) next = "/static/patients.html";
    location.href = next;
  } catch (e) {
    err.textContent = e instanceof ApiError && e.status === 401 ? "Wrong username or password."
      : e instanceof ApiError && e.status === 429 ? "Too many failed attempts; wait a few minutes and try again."
      : (e.text ? e.text() : String(e));
    $("#login-submit").disabled = false;
  }
});
