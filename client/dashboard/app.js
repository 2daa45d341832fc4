// The pages of `rubble dashboard` (client/src/dashboard.cpp): "/" lists the campaigns,
// "/campaign/ID" shows one, refreshed every 2 s from /api/campaign/ID. Charts with Chart.js
// (client/dashboard/node_modules, served by the dashboard; nothing is fetched from elsewhere).
"use strict";

const REFRESH_MS = 2000;
const STATES = ["waiting", "queued", "running", "succeeded", "failed", "cancelled"];
const main = document.getElementById("main");
const charts = {};
let selectedRun = null;
let updates = 0;

const num = (x) => (x === undefined || x === null || x === "" ? 0 : Number(x));
const fixed = (x, d) => (Number.isFinite(x) ? x.toFixed(d) : "–");
const short = (id) => id.slice(0, 12);
const stateName = (s) => String(s).replace(/^(RUN|CAMPAIGN)_STATE_/, "").toLowerCase();

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "dataset") Object.assign(e.dataset, v);
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

async function api(path) {
  let res;
  try {
    res = await fetch(path, { cache: "no-store" });
  } catch (e) {
    throw new Error(`the dashboard does not answer (${e.message}): is rubble dashboard still running?`);
  }
  const body = await res.json().catch(() => ({ error: `HTTP ${res.status}` }));
  if (!res.ok) throw Object.assign(new Error(body.error || `HTTP ${res.status}`), { status: res.status });
  return body;
}

function showError(e) {
  const title = e.status === 404 ? "Not found" : e.status === 503 ? "The rubble-server is not reachable" : "Error";
  main.replaceChildren(el("div", { class: "error", id: "error", dataset: { status: e.status || 0 } },
    el("h2", {}, title), el("p", {}, e.message), el("p", {}, el("a", { href: "/" }, "All campaigns"))));
  document.body.dataset.state = "error";
}

// ---- the list of campaigns -------------------------------------------------------------------

async function campaignsPage() {
  const data = await api("/api/campaigns");
  document.getElementById("server").textContent = `campaigns of ${data.server}`;
  const rows = data.campaigns.map((c) => el("tr", { dataset: { campaignId: c.id } },
    el("td", {}, el("a", { href: `/campaign/${c.id}` }, c.name || c.id)), el("td", {}, short(c.id)),
    el("td", {}, stateName(c.state)), el("td", {}, num(c.shear_runs.succeeded)), el("td", {}, num(c.shear_runs.total)),
    el("td", {}, c.created || "")));
  main.replaceChildren(el("h2", {}, "Campaigns"), rows.length
    ? el("table", { id: "campaigns" }, el("tr", {}, ...["name", "id", "state", "succeeded", "shear runs", "created"]
      .map((h) => el("th", {}, h))), ...rows)
    : el("p", { id: "no-campaigns" }, "No campaigns on this server yet."));
  document.body.dataset.state = "ready";
}

// ---- one campaign ----------------------------------------------------------------------------

function duration(seconds) {
  if (!(seconds >= 0)) return "unknown";
  const h = Math.floor(seconds / 3600), m = Math.floor((seconds % 3600) / 60), s = Math.round(seconds % 60);
  return h > 0 ? `${h} h ${m} min` : m > 0 ? `${m} min ${s} s` : `${s} s`;
}

function runRow(r) {
  const w = (r.result && r.result.window) || {};
  const done = stateName(r.state) === "succeeded";
  const cell = (x, d) => el("td", {}, done ? fixed(num(x), d) : "–");
  const tr = el("tr", { dataset: { runId: r.id, state: stateName(r.state) } },
    el("td", {}, short(r.id)), el("td", {}, r.kind === "JOB_KIND_PACKING" ? "(packing)" : r.configuration),
    el("td", {}, num(r.packing_seed)), el("td", {}, stateName(r.state)), cell(w.mean_shear_force, 2),
    cell(w.max_shear_force, 2), cell(w.mean_shear_resistance, 0), cell(w.max_shear_strength, 0),
    el("td", {}, done ? num(r.result.breakage_events) : "–"));
  if (r.id === selectedRun) tr.classList.add("selected");
  if (done && r.kind === "JOB_KIND_SHEAR") tr.addEventListener("click", () => { selectedRun = r.id; refresh(); });
  return tr;
}

function chart(id, config, points) {
  if (charts[id]) charts[id].destroy();
  const canvas = document.getElementById(id);
  config.options = Object.assign({ animation: false, responsive: true, maintainAspectRatio: false }, config.options);
  charts[id] = new Chart(canvas, config);
  canvas.dataset.points = points;
}

const axes = (x, y) => ({ scales: { x: { type: "linear", title: { display: true, text: x } },
                                    y: { title: { display: true, text: y } } } });

function drawConfigurations(analysis) {
  const conf = (analysis && analysis.configurations) || [];
  const labels = conf.map((c) => c.configuration);
  chart("chart-config", { type: "bar", data: { labels, datasets: [
    { label: "S̄ (N)", data: conf.map((c) => num(c.mean_shear_force.mean)) },
    { label: "Sᵐ (N)", data: conf.map((c) => num(c.max_shear_force.mean)) }] },
    options: { plugins: { title: { display: true, text: "S̄ and Sᵐ per configuration (mean over packings)" } } } },
    2 * conf.length);
}

async function drawRun(run) {
  if (!run) {
    for (const id of ["chart-record", "chart-breakage"]) document.getElementById(id).dataset.points = 0;
    return;
  }
  const s = await api(`/api/run/${run}/series`);
  const xy = (ys) => s.shear_displacement.map((d, k) => ({ x: d * 1e3, y: num(ys[k]) }));
  chart("chart-record", { type: "scatter", data: { datasets: [{ label: `S, run ${short(run)}`,
    data: xy(s.shear_force), showLine: true, pointRadius: 0 }] },
    options: Object.assign(axes("δ (mm)", "S (N)"), { plugins: { title: { display: true, text: "shear force against δ" } } }) },
    s.shear_force.length);
  // From δ = 0 with the events before shearing (release, consolidation), so that what the
  // preparation broke shows as the step at the origin, not as part of the first interval.
  const breakage = [{ x: 0, y: num(s.breakage_events_before_shearing) }].concat(xy(s.breakage_count));
  chart("chart-breakage", { type: "scatter", data: { datasets: [{ label: `breakage events, run ${short(run)}`,
    data: breakage, showLine: true, stepped: true, pointRadius: 0 }] },
    options: Object.assign(axes("δ (mm)", "events (cumulative)"), { plugins: { title: { display: true, text: "breakage over δ" } } }) },
    breakage.length);
}

function fitsTable(analysis) {
  const fits = (analysis && analysis.mohr_coulomb) || [];
  if (!fits.length) return el("p", { id: "no-fits" }, "No Mohr–Coulomb fits yet (they need three pressures).");
  return el("table", { id: "fits" }, el("tr", {}, ...["key", "quantity", "points", "c_R (kPa)", "φ_R (°)", "r²"]
    .map((h) => el("th", {}, h))), ...fits.map((f) => el("tr", {}, el("td", {}, f.key), el("td", {}, f.quantity),
    el("td", {}, f.points), el("td", {}, fixed(num(f.cohesion) / 1e3, 2)), el("td", {}, fixed(num(f.friction_angle), 1)),
    el("td", {}, fixed(num(f.r_squared), 3)))));
}

async function campaignPage(id) {
  const data = await api(`/api/campaign/${encodeURIComponent(id)}`);
  const c = data.campaign, k = c.shear_runs;
  document.title = `rubble: ${c.name}`;
  const shear = data.runs.filter((r) => r.kind === "JOB_KIND_SHEAR");
  const done = shear.filter((r) => stateName(r.state) === "succeeded");
  if (!selectedRun || !done.some((r) => r.id === selectedRun)) selectedRun = done.length ? done[0].id : null;
  const counts = el("p", { class: "counts", id: "counts" }, ...STATES.map((s) =>
    el("span", {}, `${s} `, el("b", { id: `count-${s}` }, num(k[s])))), el("span", {}, "of ",
    el("b", { id: "count-total" }, num(k.total)), " shear runs"));
  const rate = el("p", { id: "rate" }, "throughput ", el("b", { id: "runs-per-hour" }, fixed(data.runs_per_hour, 1)),
    " runs/h; ETA ", el("b", { id: "eta" }, duration(data.eta_seconds)));
  const table = el("table", { id: "runs" }, el("tr", {}, ...["run", "configuration", "seed", "state", "S̄ (N)",
    "Sᵐ (N)", "τ̄_R (Pa)", "τ_Rᵐ (Pa)", "breakage"].map((h) => el("th", {}, h))), ...data.runs.map(runRow));
  const box = (id) => el("div", { class: "chart" }, el("canvas", { id }));
  main.replaceChildren(el("h2", { id: "title", dataset: { campaignId: c.id, state: stateName(c.state) } },
    `${c.name} — ${stateName(c.state)}`), counts, rate,
    el("div", { class: "charts" }, box("chart-record"), box("chart-breakage"), box("chart-config")),
    el("h3", {}, "Mohr–Coulomb fits"), fitsTable(data.analysis), el("h3", {}, "Runs"), table);
  drawConfigurations(data.analysis);
  await drawRun(selectedRun);
  document.body.dataset.state = stateName(c.state) === "active" ? "live" : "done";
}

async function refresh() {
  const m = location.pathname.match(/^\/campaign\/([^/]+)$/);
  try {
    if (m) await campaignPage(decodeURIComponent(m[1]));
    else await campaignsPage();
  } catch (e) {
    showError(e);
  }
  document.body.dataset.updates = ++updates;
}

async function loop() {
  await refresh();
  setTimeout(loop, REFRESH_MS);
}
loop();
