import { frame, get, post, patch, $, esc, fmt, params, clearErrors, showErrors, CLINICAL, CLINICAL_LABEL } from "./api.js";

await frame("patients");
const form = $("#patient-form");
const ROM = CLINICAL.flatMap((j) => [`${j}_min_deg`, `${j}_max_deg`]);
$("#rom-rows").innerHTML = CLINICAL.map((j) => `<tr><th scope="row">${CLINICAL_LABEL[j]}</th>
  ${["min", "max"].map((s) => `<td><div class="field" style="margin:0">
     <input id="${j}_${s}_deg" name="${j}_${s}_deg" type="number" step="1" min="-90" max="180"
            aria-label="${CLINICAL_LABEL[j]} ${s === "min" ? "minimum" : "maximum"} [deg]">
     <div class="err" data-err-for="${j}_${s}_deg"></div></div></td>`).join("")}</tr>`).join("");

let current = null; // the patient being edited, or null for a new one

async function loadList() {
  const q = $("#search").value.trim();
  const page = await get("/patients", { q, limit: 200 });
  const body = $("#patients-table tbody");
  body.innerHTML = page.items.map((p) => `<tr data-id="${p.id}"${current && current.id === p.id ? ' class="selected"' : ""}>
      <td><button type="button" class="linkish edit" data-id="${p.id}" aria-label="Edit patient ${esc(p.code)}">${esc(p.code)}</button></td>
      <td>${esc(p.leg_side)}</td><td class="num">${fmt(p.body_mass_kg, 1)}</td><td class="num">${fmt(p.height_m, 2)}</td>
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
  form.height_m.value = p ? p.height_m : 1.7;
  for (const k of ROM) form[k].value = p ? p[k] : "";
  form.notes.value = p ? p.notes : "";
  $("#form-h").textContent = p ? `Edit patient ${p.code}` : "New patient";
  $("#save-patient").textContent = p ? "Save changes" : "Create patient";
  for (const [id, href] of [["#to-exercise", "exercise"], ["#to-history", "history"]]) {
    $(id).hidden = !p;
    if (p) $(id).href = `/static/${href}.html?patient=${p.id}`;
  }
}

async function edit(id) {
  current = await get(`/patients/${id}`);
  fill(current);
  history.replaceState(null, "", `?patient=${id}`);
  await loadList();
  form.body_mass_kg.focus();
}

function body() {
  const num = (v) => (v === "" ? null : Number(v));
  const b = {
    leg_side: form.querySelector("input[name=leg_side]:checked").value,
    body_mass_kg: num(form.body_mass_kg.value),
    height_m: num(form.height_m.value),
    notes: form.notes.value,
  };
  for (const k of ROM) { const v = num(form[k].value); if (v !== null || current) b[k] = v; }
  if (current) { for (const k of ROM) if (b[k] === null) delete b[k]; }
  else b.code = form.code.value.trim();
  return b;
}

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  clearErrors(form);
  $("#saved").hidden = true;
  try {
    const p = current ? await patch(`/patients/${current.id}`, body()) : await post("/patients", body());
    const created = !current;
    current = p;
    fill(p);
    $("#saved").textContent = created ? `Patient ${p.code} created.` : `Patient ${p.code} saved.`;
    $("#saved").hidden = false;
    history.replaceState(null, "", `?patient=${p.id}`);
    await loadList();
  } catch (e) {
    showErrors(form, e);
  }
});

$("#search-form").addEventListener("submit", (ev) => { ev.preventDefault(); loadList(); });
$("#search").addEventListener("input", () => { clearTimeout(window._st); window._st = setTimeout(loadList, 250); });
$("#new-patient").addEventListener("click", () => { current = null; fill(null); history.replaceState(null, "", "?"); loadList(); form.code.focus(); });

const pid = Number(params().get("patient"));
if (pid) await edit(pid); else { fill(null); await loadList(); }
