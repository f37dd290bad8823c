// The sessions page: the table (sorted, filtered, picked), compare, trend, upload.
// The server draws the pictures (SVG); this script asks for them and lays out the rest.
// Every text from the campaign goes in as text (textContent), never as markup.
"use strict";

const state = {
  rows: [], flags: [], terms: [], vehicles: [], version: -1, maxUpload: 0,
  sortKey: "start_utc", sortDir: -1, selected: new Set(), loading: false, lastLoad: 0,
};
const $ = (id) => document.getElementById(id);
const AXES = ["roll", "pitch", "yaw"];

function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else if (k === "dataset") Object.assign(node.dataset, v);
    else node.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children) {
    if (c === null || c === undefined) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

function duration(s) {
  if (s === null || s === undefined) return "—";
  if (s < 120) return `${s.toFixed(0)} s`;
  if (s < 7200) return `${(s / 60).toFixed(1)} min`;
  return `${(s / 3600).toFixed(2)} h`;
}

function seconds(s) {
  if (s === null || s === undefined) return "";
  if (s < 90) return `${Math.round(s)} s`;
  return `${Math.round(s / 60)} min`;
}

async function getJSON(url) {
  const r = await fetch(url, { cache: "no-store" });
  const doc = await r.json().catch(() => ({ detail: `${r.status} ${r.statusText}` }));
  if (!r.ok) throw new Error(doc.detail || `${r.status}`);
  return doc;
}

// -- loading --------------------------------------------------------------------------
async function load(rescan) {
  if (state.loading) return;
  state.loading = true;
  try {
    const doc = await getJSON(`api/flights${rescan ? "?rescan=1" : ""}`);
    state.rows = doc.flights;
    state.flags = doc.flags;
    state.terms = doc.terms;
    state.vehicles = doc.vehicles;
    state.version = doc.progress.version;
    state.maxUpload = doc.max_upload_bytes;
    state.lastLoad = Date.now();
    $("title").textContent = doc.title || "Flight-test campaign";
    $("root").textContent = doc.root;
    renderOptions();
    renderFlags();
    renderProgress(doc.progress);
    renderTable();
  } catch (err) {
    showProblem(`cannot read the campaign: ${err.message}`);
  } finally {
    state.loading = false;
  }
}

async function poll() {
  try {
    const p = await getJSON("api/progress");
    renderProgress(p);
    if (p.version !== state.version && Date.now() - state.lastLoad > 1200) await load(false);
  } catch (err) {
    showProblem(`the server does not answer: ${err.message}`);
  }
  setTimeout(poll, 1000);
}

function showProblem(text) {
  const box = $("progress");
  box.classList.add("problem");
  box.querySelector(".text").textContent = text;
}

function renderProgress(p) {
  const box = $("progress");
  const s = p.by_state || {};
  const done = (s.done || 0) + (s.failed || 0);
  const busy = (s.waiting || 0) + (s.estimating || 0);
  const parts = [`${done} of ${p.total} estimated`];
  if (s.failed) parts.push(`${s.failed} failed`);
  if (s.estimating) parts.push(`${s.estimating} on the cluster`);
  if (s.waiting) parts.push(`${s.waiting} waiting`);
  if (s["being written"]) parts.push(`${s["being written"]} being written`);
  if (p.eta_s !== null && p.eta_s !== undefined && busy) parts.push(`about ${seconds(p.eta_s)} left`);
  parts.push(p.cluster);
  if (p.problem) parts.push(p.problem);
  box.classList.toggle("problem", Boolean(p.problem));
  box.classList.toggle("done", !busy);
  box.querySelector(".text").textContent = parts.join(" · ");
  box.querySelector(".fill").style.width = `${p.total ? (100 * done) / p.total : 0}%`;
  box.dataset.working = busy ? "yes" : "no";
}

// -- options, flags -------------------------------------------------------------------
function fillSelect(select, values, first) {
  const keep = select.value;
  select.replaceChildren(el("option", { value: "", text: first }),
    ...values.map((v) => el("option", { value: v, text: v })));
  if (values.includes(keep)) select.value = keep;
}

function renderOptions() {
  fillSelect($("vehicle-filter"), state.vehicles, "all vehicles");
  fillSelect($("trend-vehicle"), state.vehicles, "every vehicle");
  const term = $("trend-term");
  const keep = term.value;
  term.replaceChildren(...state.terms.map((t) => el("option", { value: t, text: t })));
  const flagged = state.flags.length ? state.flags[0].parameter : null;
  term.value = state.terms.includes(keep) ? keep
    : flagged && state.terms.includes(flagged) ? flagged
      : state.terms.find((t) => t.startsWith("B")) || state.terms[0] || "";
  $("vehicles").replaceChildren(...state.vehicles.map((v) => el("option", { value: v })));
}

function renderFlags() {
  const box = $("flags");
  if (!state.flags.length) {
    const estimated = state.rows.some((r) => r.state === "done");
    box.replaceChildren(el("p", { class: "noflags", text: estimated
      ? "No vehicle's motor effectiveness dropped against its own history or the fleet."
      : "" }));
    return;
  }
  const byVehicle = new Map();
  for (const f of state.flags) {
    if (!byVehicle.has(f.vehicle)) byVehicle.set(f.vehicle, []);
    byVehicle.get(f.vehicle).push(f);
  }
  box.replaceChildren(...[...byVehicle].map(([vehicle, flags]) => {
    const item = el("div", { class: "flag", dataset: { vehicle, term: flags[0].parameter },
      title: "draw this term's trend" }, el("b", { text: `${vehicle} flagged` }),
    el("ul", {}, ...flags.map((f) => el("li", { text: f.reason }))));
    item.addEventListener("click", () => {
      $("trend-term").value = flags[0].parameter;
      $("trend-vehicle").value = "";
      drawTrend();
    });
    return item;
  }));
}

// -- the table ------------------------------------------------------------------------
function verdictWord(row, axis) {
  const a = (row.axes || {})[axis];
  return a ? a.verdict : "";
}

function sortValue(row, key) {
  if (AXES.includes(key)) return verdictWord(row, key);
  const v = row[key];
  return v === null || v === undefined ? "" : v;
}

function matches(row) {
  const vehicle = $("vehicle-filter").value;
  if (vehicle && row.vehicle !== vehicle) return false;
  const verdict = $("verdict-filter").value;
  const axes = Object.values(row.axes || {});
  if (verdict === "usable" && !(axes.length && axes.every((a) => a.usable))) return false;
  if (verdict === "unusable" && !axes.some((a) => !a.usable)) return false;
  if (verdict === "failed" && row.state !== "failed") return false;
  if (verdict === "busy" && ["done", "failed"].includes(row.state)) return false;
  if (verdict === "flagged" && !(row.flags || []).length) return false;
  const words = $("filter").value.trim().toLowerCase().split(/\s+/).filter(Boolean);
  if (!words.length) return true;
  const hay = [row.vehicle, row.path, row.kind, row.start_utc, row.frame, row.excitation,
    row.card, row.faults, row.pushes, row.state, row.error, row.actuator, row.fit,
    ...(row.flags || []), ...axes.map((a) => a.verdict)].join(" ").toLowerCase();
  return words.every((w) => hay.includes(w));
}

function visibleRows() {
  const rows = state.rows.filter(matches);
  const k = state.sortKey;
  rows.sort((a, b) => {
    const x = sortValue(a, k), y = sortValue(b, k);
    const c = typeof x === "number" && typeof y === "number" ? x - y
      : String(x).localeCompare(String(y), undefined, { numeric: true });
    return state.sortDir * c || String(b.start_utc).localeCompare(String(a.start_utc));
  });
  return rows;
}

function chip(axis) {
  if (!axis) return el("span", { class: "dim", text: "—" });
  const why = [axis.reasons, axis.poorly_determined && `poorly determined: ${axis.poorly_determined}`]
    .filter(Boolean).join("; ");
  return el("span", { class: `chip level-${axis.level}`, style: `background:${axis.color}`,
    title: why || axis.verdict, text: axis.verdict });
}

function vehicleCell(row) {
  const td = el("td", { class: "vehicle", title: row.path }, el("div", { text: row.vehicle }));
  if (row.state === "failed") {
    td.append(el("div", { class: "status-failed", text: "could not be read" }));
  } else if (row.state !== "done") {
    td.append(el("div", { class: "status-busy", text: row.state }));
  }
  if ((row.flags || []).length) {
    td.append(el("span", { class: "chip flagged", title: row.flags.join("\n"), text: "FLAGGED" }));
  }
  return td;
}

function whenText(row) {
  const t = String(row.start_utc || "").replace("T", " ").replace("+00:00", "");
  return row.date_from === "name" ? t.slice(0, 10) : t.slice(0, 16);
}

const DATE_FROM = { tlog: "the station's clock in the tlog", name: "the date in the file name",
  mtime: "the file's modification time", unknown: "unknown" };

function cells(row) {
  const text = (value, cls, title) => el("td", { class: cls ? `text ${cls}` : "text",
    text: value || "—", title });
  const axes = row.axes || {};
  // the three verdicts: a column each on a laptop, stacked in one on a tablet
  const verdicts = [...AXES.map((a) => el("td", { class: `axis axis-${a} wide-axis` }, chip(axes[a]))),
    el("td", { class: "verdicts narrow" }, ...AXES.filter((a) => axes[a]).map((a) =>
      el("div", {}, el("span", { class: "axis-name", text: a }), chip(axes[a]))))];
  if (row.state === "failed") {
    return [el("td", { class: "error", colspan: 4, text: row.error || "" }), ...verdicts,
      text("", "wide"), text("", "wide")];
  }
  return [text(row.excitation, null, row.excitation_detail),
    el("td", { class: "text", text: row.card || "—", dataset: { state: row.card_state || "" } }),
    text(row.faults), text(row.pushes), ...verdicts,
    text(row.actuator, "wide"), text(row.fit, "wide", row.fit_detail)];
}

function renderTable() {
  const rows = visibleRows();
  const body = $("flights").tBodies[0];
  const known = new Set(state.rows.map((r) => r.id));
  for (const id of [...state.selected]) if (!known.has(id)) state.selected.delete(id);
  body.replaceChildren(...rows.map((row) => {
    const pick = el("input", { type: "checkbox", "aria-label": `select ${row.vehicle} ${row.start_utc}`,
      checked: state.selected.has(row.id) });
    pick.addEventListener("change", () => {
      if (pick.checked) state.selected.add(row.id); else state.selected.delete(row.id);
      tr.classList.toggle("selected", pick.checked);
      renderSelection();
    });
    const open = el("a", { href: `flight/${row.id}`, target: "_blank", rel: "noopener",
      title: `${row.kind === "session" ? "the session's report" : "the log's page"}; started `
        + `${row.start_utc} (from ${DATE_FROM[row.date_from] || row.date_from})`,
      text: whenText(row) });
    const when = el("td", { class: "when" }, open);
    if (row.kind === "session") {
      when.append(" ", el("a", { href: `flight/${row.id}/estimate`, target: "_blank",
        rel: "noopener", class: "note", text: "estimate" }));
    }
    const tr = el("tr", { class: [state.selected.has(row.id) && "selected",
      (row.flags || []).length && "flagged", row.state === "failed" && "failed"]
      .filter(Boolean).join(" "), dataset: { id: row.id, vehicle: row.vehicle, state: row.state } },
    el("td", { class: "pick" }, pick),
    vehicleCell(row),
    when,
    el("td", { text: duration(row.duration_s) }),
    el("td", { class: "wide", text: row.frame || "—" }),
    el("td", { class: "wide", text: row.kind }),
    ...cells(row));
    return tr;
  }));
  $("count").textContent = `${rows.length} of ${state.rows.length} flights`;
  for (const th of $("flights").tHead.rows[0].cells) {
    th.classList.toggle("sorted-asc", th.dataset.key === state.sortKey && state.sortDir > 0);
    th.classList.toggle("sorted-desc", th.dataset.key === state.sortKey && state.sortDir < 0);
  }
  renderSelection();
}

function renderSelection() {
  const n = state.selected.size;
  const button = $("compare-btn");
  button.disabled = n < 1;
  button.textContent = n ? `Compare ${n} selected` : "Compare selected";
  $("vehicle-btn").disabled = !$("vehicle-filter").value;
  const ids = [...state.selected].join(",");
  $("csv").href = `api/table.csv${ids ? `?ids=${ids}` : ""}`;
  $("parquet").href = `api/table.parquet${ids ? `?ids=${ids}` : ""}`;
}

// -- compare and trend ----------------------------------------------------------------
function closeButton(panel) {
  const b = el("button", { type: "button", class: "close", text: "Close" });
  b.addEventListener("click", () => { panel.hidden = true; panel.replaceChildren(); });
  return b;
}

function svgFigure(svgText, cls) {
  const fig = el("figure", { class: cls });
  fig.innerHTML = svgText; // drawn and escaped by the server (gcs/campaign/svg.py)
  return fig;
}

async function drawCompare() {
  const ids = state.rows.filter((r) => state.selected.has(r.id)).map((r) => r.id);
  const panel = $("compare");
  panel.hidden = false;
  panel.replaceChildren(el("p", { class: "note", text: "drawing…" }));
  try {
    const doc = await getJSON(`api/compare?ids=${ids.join(",")}`);
    const key = el("table", { class: "key" }, el("tr", {},
      ...["#", "vehicle", "started (UTC)", "test card", "faults", "pushes"].map((h) => el("th", { text: h }))),
    ...doc.flights.map((f) => el("tr", {}, el("td", { text: f.n }), el("td", { text: f.vehicle }),
      el("td", { text: String(f.start_utc || "").replace("T", " ") }), el("td", { text: f.card || "—" }),
      el("td", { text: f.faults || "—" }), el("td", { text: f.pushes || "—" }))));
    const grid = el("div", { class: "grid", style: `grid-template-columns: repeat(auto-fill, minmax(${Math.min(doc.width, panel.clientWidth - 24) - 40}px, 1fr))` },
      ...doc.terms.map((t) => svgFigure(t.svg, "term")));
    panel.replaceChildren(closeButton(panel),
      el("h2", { text: `${doc.flights.length} flights compared, every model term` }),
      el("p", { class: "note", text: "Each flight's estimate ±2σ (hollow grey: its axis not usable), the model it flew (black bar; white: after a push in flight), ▼ a push, ✕ a fault." }),
      key, grid);
  } catch (err) {
    panel.replaceChildren(closeButton(panel), el("p", { class: "error", text: `cannot compare: ${err.message}` }));
  }
}

async function drawTrend() {
  const term = $("trend-term").value;
  if (!term) return;
  const vehicle = $("trend-vehicle").value;
  const panel = $("trend");
  panel.hidden = false;
  panel.replaceChildren(el("p", { class: "note", text: "drawing…" }));
  try {
    const width = Math.max(480, Math.min(1400, Math.round(panel.clientWidth - 24)));
    const doc = await getJSON(`api/trend?term=${encodeURIComponent(term)}&width=${width}`
      + (vehicle ? `&vehicle=${encodeURIComponent(vehicle)}` : ""));
    panel.replaceChildren(closeButton(panel),
      el("h2", { text: `${term} across ${doc.points} flights${vehicle ? ` of ${vehicle}` : ""}` }),
      ...doc.flags.map((f) => el("p", { class: "reasons", text: `flagged: ${f.reason}` })),
      svgFigure(doc.svg, "trend-figure"));
  } catch (err) {
    panel.replaceChildren(closeButton(panel), el("p", { class: "error", text: `cannot draw: ${err.message}` }));
  }
}

// -- upload ---------------------------------------------------------------------------
async function upload() {
  const out = $("upload-result");
  const file = $("upload-file").files[0];
  const vehicle = $("upload-vehicle").value.trim();
  const token = $("upload-token").value;
  out.className = "refused";
  if (!file) { out.textContent = "choose a log file first"; return; }
  if (state.maxUpload && file.size > state.maxUpload) {
    out.textContent = `refused: the file is over the upload limit of ${Math.round(state.maxUpload / 1e6)} MB: nothing was sent`;
    return;
  }
  out.className = "";
  out.textContent = `sending ${file.name} (${(file.size / 1e6).toFixed(1)} MB)…`;
  try {
    const r = await fetch(`api/upload?vehicle=${encodeURIComponent(vehicle)}&name=${encodeURIComponent(file.name)}`,
      { method: "POST", body: file, headers: { "Content-Type": "application/octet-stream",
        Authorization: `Bearer ${token}` } });
    const doc = await r.json().catch(() => ({ detail: `${r.status} ${r.statusText}` }));
    if (r.ok) {
      out.className = "stored";
      out.textContent = doc.message;
      await load(true);
    } else {
      out.className = "refused";
      out.textContent = `refused (${r.status}): ${doc.detail}`;
    }
  } catch (err) {
    out.className = "refused";
    out.textContent = `the upload did not reach the station: ${err.message}`;
  }
}

// -- wiring ---------------------------------------------------------------------------
for (const th of document.querySelectorAll("#flights th[data-key]")) {
  th.addEventListener("click", () => {
    const key = th.dataset.key;
    state.sortDir = state.sortKey === key ? -state.sortDir : (key === "start_utc" ? -1 : 1);
    state.sortKey = key;
    renderTable();
  });
}
for (const id of ["filter", "vehicle-filter", "verdict-filter"]) {
  $(id).addEventListener("input", renderTable);
}
$("pick-all").addEventListener("change", (e) => {
  for (const r of visibleRows()) {
    if (e.target.checked) state.selected.add(r.id); else state.selected.delete(r.id);
  }
  renderTable();
});
$("vehicle-btn").addEventListener("click", () => {
  const v = $("vehicle-filter").value;
  for (const r of state.rows) if (r.vehicle === v && r.state === "done") state.selected.add(r.id);
  renderTable();
});
$("clear-btn").addEventListener("click", () => { state.selected.clear(); $("pick-all").checked = false; renderTable(); });
$("compare-btn").addEventListener("click", drawCompare);
$("trend-btn").addEventListener("click", drawTrend);
$("upload-btn").addEventListener("click", upload);
load(true).then(() => setTimeout(poll, 1000));
