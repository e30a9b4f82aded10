// springwatch HMI: the state from /api/state, live updates from /api/events (server-sent
// events; the browser reconnects by itself), trends from /api/history. No framework, no build.
"use strict";

// Every error the page meets is kept (the browser test reads them; none is expected).
window.__errors = [];
window.addEventListener("error", (e) => window.__errors.push(String(e.message)));
window.addEventListener("unhandledrejection", (e) => window.__errors.push(String(e.reason)));
const consoleError = console.error.bind(console);
console.error = (...args) => { window.__errors.push(args.map(String).join(" ")); consoleError(...args); };

const SPRINGS = ["k1y", "k2y", "k3y", "k4y"];
const TREND_COLOURS = ["#1f4e79", "#2e6b30", "#5b2a86", "#5d4037"];
const HOUR_S = 3600;
// The trend ranges offered: beyond the hour the HMI keeps a point a minute.
const RANGES = [["1 h", HOUR_S], ["8 h", 8 * HOUR_S], ["24 h", 24 * HOUR_S], ["7 d", 7 * 24 * HOUR_S]];
let rangeS = HOUR_S;
const SVG = "http://www.w3.org/2000/svg";
const STALE_AFTER_MS = 2000;
const PRIORITY_RANK = { none: 0, warning: 1, alarm: 2, critical: 3 };

// On a plant PC the HMI shows several screens: the one shown is in the address (?screen=),
// so a reload or a bookmark keeps it. None: the HMI's first.
const SCREEN = new URLSearchParams(location.search).get("screen");
const onScreen = (path) => SCREEN === null ? path : path + (path.includes("?") ? "&" : "?") + "screen=" + encodeURIComponent(SCREEN);

let state = null;
let session = { user: null, csrf: null };
let lastMessageMs = 0;
let springChart = null, loadChart = null;
const springData = [[]].concat(SPRINGS.flatMap(() => [[], [], []]));
const loadData = [[], [], [], []];

const $ = (id) => document.getElementById(id);
const el = (tag, cls, text) => { const e = document.createElement(tag); if (cls) e.className = cls; if (text !== undefined) e.textContent = text; return e; };
const pct = (x) => (x >= 0 ? "+" : "−") + Math.abs(100 * x).toFixed(1) + " %";
const clock = (ms) => new Date(ms).toLocaleTimeString();

async function api(path, options) {
  const r = await fetch(path, Object.assign({ credentials: "same-origin" }, options || {}));
  if (!r.ok) throw new Error(path + ": " + r.status + " " + (await r.text()));
  return r.json();
}

function annunciated(a) { return a.state === "unacknowledged" || a.state === "acknowledged" || a.state === "returned-to-normal-unacknowledged"; }

// The worst annunciated priority among these alarm sources.
function worstPriority(sources) {
  let worst = "none";
  for (const a of (state ? state.alarms : [])) {
    if (a.kind !== "notice" && sources.includes(a.source) && annunciated(a) && a.active && PRIORITY_RANK[a.priority] > PRIORITY_RANK[worst]) worst = a.priority;
  }
  return worst;
}

function renderSupports() {
  const box = $("supports");
  box.textContent = "";
  const groups = new Map((state.estimate ? state.estimate.groups : []).map((g) => [g.name, g]));
  for (const s of state.supports) {
    const tile = el("div", "support");
    tile.id = "support-" + s.index;
    const p = worstPriority(s.groups);
    if (p !== "none") tile.classList.add("prio-" + p);
    tile.dataset.priority = p;
    tile.appendChild(el("h3", null, "support " + s.index));
    tile.appendChild(orbitFigure(s.index));
    for (const name of s.groups) {
      const g = groups.get(name);
      const row = el("div", "spring");
      row.id = "spring-" + name;
      row.appendChild(el("span", null, name));
      const bar = el("div", "bar");
      if (g && g.nominal > 0) {
        // 0 to 120 % of nominal across the bar.
        const scale = (x) => Math.max(0, Math.min(100, (100 * x) / (1.2 * g.nominal)));
        const fill = el("div", "fill"); fill.style.width = scale(g.value) + "%"; bar.appendChild(fill);
        const lo = scale(g.value - 2 * g.sigma), hi = scale(g.value + 2 * g.sigma);
        const band = el("div", "band"); band.style.left = lo + "%"; band.style.width = Math.max(0.5, hi - lo) + "%"; bar.appendChild(band);
        const nom = el("div", "nominal"); nom.style.left = scale(g.nominal) + "%"; bar.appendChild(nom);
        const sized = `${name}: ${pct(g.change)} ± ${(100 * g.change_sigma).toFixed(1)} %`;
        if (!g.identifiable && !g.loss_at_least && !g.sized_by_modes) row.classList.add("undetermined");
        row.title = g.identifiable ? sized
          : g.loss_at_least ? `${sized}, at least: a later change would go unseen`
          : g.sized_by_modes ? `${sized}, sized by the suspension modes: the harmonic fit does not see it change`
          : `${name}: the data cannot tell yet`;
      }
      row.appendChild(bar);
      const shown = !g ? "" : g.identifiable ? pct(g.change) : g.loss_at_least ? "≤ " + pct(g.change) : g.sized_by_modes ? "≈ " + pct(g.change) : "?";
      row.appendChild(el("span", "value", shown));
      tile.appendChild(row);
    }
    box.appendChild(tile);
  }
  // The verdict in words: which spring, how far, since when.
  const springAlarms = state.alarms.filter((a) => a.kind === "spring" && a.active && annunciated(a));
  springAlarms.sort((a, b) => PRIORITY_RANK[b.priority] - PRIORITY_RANK[a.priority]);
  const v = $("verdict");
  v.className = "verdict";
  if (springAlarms.length) {
    const a = springAlarms[0];
    v.classList.add("prio-" + a.priority);
    v.textContent = `${a.source}: ${(100 * a.loss).toFixed(0)} % softer since ${clock(a.first_crossed_unix_ms)} (${a.priority})` +
      (springAlarms.length > 1 ? `, and ${springAlarms.length - 1} more` : "");
  } else if (!state.estimate) {
    v.textContent = "Waiting for the first estimate.";
  } else {
    v.textContent = state.estimate.groups.some((g) => !g.identifiable) ? "No spring alarmed; some springs the data cannot tell yet." : "All springs within their limits.";
  }
}

// The rows are rebuilt only when an alarm or the login changed: a button does not vanish
// under the operator's pointer with every update.
let alarmsShown = "";

function renderAlarms() {
  const body = $("alarms").tBodies[0];
  const shown = state.alarms.filter((a) => a.state !== "normal" && a.kind !== "notice");
  shown.sort((a, b) => PRIORITY_RANK[b.priority] - PRIORITY_RANK[a.priority] || a.first_crossed_unix_ms - b.first_crossed_unix_ms);
  const key = JSON.stringify([session.user, shown]);
  if (key === alarmsShown) return;
  alarmsShown = key;
  body.textContent = "";
  $("no-alarms").hidden = shown.length > 0;
  for (const a of shown) {
    const tr = el("tr", a.state);
    tr.id = "alarm-" + a.source;
    tr.appendChild(el("td", "prio-" + a.priority, a.priority));
    tr.appendChild(el("td", null, a.source));
    tr.appendChild(el("td", "state", a.state));
    tr.appendChild(el("td", null, a.first_crossed_unix_ms ? clock(a.first_crossed_unix_ms) : ""));
    tr.appendChild(el("td", null, a.kind === "spring" ? `${(100 * a.loss).toFixed(1)} ± ${(100 * a.loss_sigma).toFixed(1)} % (${(100 * a.loss_bound).toFixed(1)} %)` : a.message));
    tr.appendChild(el("td", null, a.opinion ? `${a.opinion} (${a.opinion_agrees ? "agrees" : "differs"})` : ""));
    const actions = el("td");
    if (session.user) {
      if (a.state === "unacknowledged" || a.state === "returned-to-normal-unacknowledged") actions.appendChild(button("Acknowledge", "ack-" + a.source, () => act(a.source, "ack", {})));
      if (a.state === "shelved") actions.appendChild(button("Unshelve", "unshelve-" + a.source, () => act(a.source, "unshelve", {})));
      else {
        // Shelving needs a duration and a reason, typed in the row.
        const hours = el("input"); hours.id = "shelve-hours-" + a.source; hours.value = "8"; hours.size = 3; hours.title = "hours";
        const reason = el("input"); reason.id = "shelve-reason-" + a.source; reason.placeholder = "reason"; reason.size = 14;
        actions.appendChild(hours); actions.appendChild(document.createTextNode(" h "));
        actions.appendChild(reason);
        actions.appendChild(button("Shelve", "shelve-" + a.source, () => {
          const h = parseFloat(hours.value);
          if (!(h > 0) || !reason.value.trim()) { alert("Shelving needs a duration in hours and a reason."); return; }
          act(a.source, "shelve", { duration_s: h * 3600, reason: reason.value.trim() });
        }));
      }
    }
    tr.appendChild(actions);
    body.appendChild(tr);
  }
}

function button(text, id, onclick) { const b = el("button", null, text); b.id = id; b.onclick = onclick; return b; }

async function act(source, action, body) {
  try {
    await api(onScreen(`/api/alarms/${encodeURIComponent(source)}/${action}`), {
      method: "POST", headers: { "Content-Type": "application/json", "X-CSRF-Token": session.csrf || "" }, body: JSON.stringify(body),
    });
  } catch (e) { alert(e.message); }
}

function renderHealth() {
  const ul = $("health");
  ul.textContent = "";
  const e = state.estimate;
  const item = (text, bad) => { const li = el("li", bad ? "prio-warning" : null, text); ul.appendChild(li); };
  item(state.stale ? `stream: no data for ${state.data_age_s.toFixed(1)} s` : "stream: live", state.stale);
  if (e) {
    item(e.commissioned ? "commissioned" : "not commissioned: judged against the screen file", !e.commissioned);
    item(e.model_verified ? "model verified" : "model not verified against this plant", !e.model_verified);
    item(`frames received ${e.frames_received}, lost ${e.frames_lost}`, e.frames_lost > 0);
    for (const h of e.health) item(h, true);
  }
  for (const a of state.alarms.filter((a) => a.kind === "health" && a.active)) item(`${a.source}: ${a.message}`, true);
  if (state.hmi_problem) item("this view: " + state.hmi_problem, true);
  const modes = $("modes");
  modes.textContent = "";
  for (const m of (e ? e.modes : [])) modes.appendChild(el("li", null, m.identified ? `${m.freq_hz.toFixed(3)} ± ${m.sigma_freq_hz.toFixed(3)} Hz (screen file ${m.nominal_freq_hz.toFixed(2)} Hz)` : `not identified (screen file ${m.nominal_freq_hz.toFixed(2)} Hz)`));
  // The modes' own word on which spring moved, while they disagree with the spring estimates.
  if (e && e.health.includes("modes-untracked")) modes.appendChild(el("li", null, "the ambient response is too weak to track them: they do not check the spring estimates"));
  if (e && e.modes_suspect) modes.appendChild(el("li", "prio-warning", `they disagree with the spring estimates and point to ${e.modes_suspect}`));
  $("phase").textContent = e ? `${e.phase}, ${(e.speed_rad_s / (2 * Math.PI)).toFixed(2)} Hz` : "";
  $("screen").textContent = "springwatch · " + state.screen;
}

// The support orbits at the exciter harmonic, x–y and z–y, one scale for all four supports
// (so that one support moving more than the others shows). d(t) = a·sin(ψ + φ) per axis.
function orbitPoints(o, h, v) {
  const pts = [];
  for (let k = 0; k <= 48; k++) {
    const psi = (2 * Math.PI * k) / 48;
    pts.push([o.amplitude_m[h] * Math.sin(psi + o.phase_rad[h]), o.amplitude_m[v] * Math.sin(psi + o.phase_rad[v])]);
  }
  return pts;
}

function orbitFigure(index) {
  const fig = el("figure", "orbits");
  fig.id = "orbit-" + index;
  const orbits = state.estimate ? state.estimate.orbits : [];
  const o = orbits.find((x) => x.support === index);
  if (!o) { fig.appendChild(el("figcaption", "quiet", "orbit: steady operation only")); return fig; }
  const scale = Math.max(1e-9, ...orbits.flatMap((x) => x.amplitude_m));
  for (const [name, h] of [["x–y", 0], ["z–y", 2]]) {
    const pts = orbitPoints(o, h, 1);
    const svg = document.createElementNS(SVG, "svg");
    svg.setAttribute("viewBox", "-1.1 -1.1 2.2 2.2");
    svg.setAttribute("class", "orbit");
    svg.dataset.plane = name;
    const axes = document.createElementNS(SVG, "path");
    axes.setAttribute("d", "M-1 0H1M0 -1V1");
    axes.setAttribute("class", "axes");
    svg.appendChild(axes);
    const path = document.createElementNS(SVG, "polyline");
    // y up on the page.
    path.setAttribute("points", pts.map(([a, b]) => `${(a / scale).toFixed(4)},${(-b / scale).toFixed(4)}`).join(" "));
    svg.appendChild(path);
    // Stroke (peak to peak along the major axis) and its angle from the horizontal.
    const far = pts.reduce((m, p) => (Math.hypot(p[0], p[1]) > Math.hypot(m[0], m[1]) ? p : m), [0, 0]);
    let angle = (Math.atan2(far[1], far[0]) * 180) / Math.PI;
    if (angle < 0) angle += 180;
    const cell = el("div", "orbit-cell");
    cell.appendChild(svg);
    cell.appendChild(el("span", "quiet", `${name} ${(2000 * Math.hypot(far[0], far[1])).toFixed(1)} mm at ${angle.toFixed(0)}°`));
    fig.appendChild(cell);
  }
  return fig;
}

function render() {
  renderSupports();
  renderAlarms();
  renderHealth();
}

function chartOptions(title, series, width) {
  return { width, height: 220, title, scales: { x: { time: true } }, series, legend: { show: false } };
}

function fillCharts(history) {
  for (const a of springData.concat(loadData)) a.length = 0;
  for (const h of history.springs) appendSpring(h);
  for (const p of history.load) appendLoad(p);
}

// A range beyond the hour comes from the HMI's minute history.
async function showRange(label, seconds) {
  rangeS = seconds;
  for (const b of $("trend-ranges").children) b.classList.toggle("chosen", b.textContent === label);
  $("trend-range").textContent = label === "1 h" ? "last hour" : "last " + label + " (a point a minute before the last hour)";
  fillCharts(await api(onScreen("/api/history?since=" + (Date.now() - seconds * 1000))));
  springChart.setData(springData);
  loadChart.setData(loadData);
}

function initCharts(history) {
  const width = Math.max(380, $("trends-view").clientWidth - 30);
  for (const [label, seconds] of RANGES) {
    const b = button(label, "range-" + label.replace(" ", ""), () => showRange(label, seconds).catch((e) => window.__errors.push(String(e))));
    if (seconds === rangeS) b.classList.add("chosen");
    $("trend-ranges").appendChild(b);
  }
  const series = [{}];
  const bands = [];
  SPRINGS.forEach((s, i) => {
    series.push({ label: s + " % of nominal", stroke: TREND_COLOURS[i], width: 1.5 });
    series.push({ label: s + " +2σ", stroke: "transparent", show: true });
    series.push({ label: s + " −2σ", stroke: "transparent", show: true });
    bands.push({ series: [3 * i + 2, 3 * i + 3], fill: "rgba(60,60,60,0.12)" });
  });
  fillCharts(history);
  const legend = $("trend-legend");
  SPRINGS.forEach((s, i) => { const k = el("span", "key", s); k.style.borderColor = TREND_COLOURS[i]; legend.appendChild(k); });
  springChart = new uPlot(Object.assign(chartOptions("", series, width), { bands }), springData, $("trend-springs"));
  loadChart = new uPlot(Object.assign(chartOptions("", [{}, { label: "load kg", stroke: "#303030", width: 1.5 }, { stroke: "transparent" }, { stroke: "transparent" }], width), { bands: [{ series: [2, 3], fill: "rgba(60,60,60,0.12)" }] }), loadData, $("trend-load"));
}

// One history point: per spring [value/nominal, sigma/nominal] or null. A value the data do
// not determine (σ over a third of nominal) is left out of the trend rather than drawn as one.
function appendSpring(p) {
  springData[0].push(p.unix_ms / 1000);
  SPRINGS.forEach((s, i) => {
    const v = p.springs[i];
    const shown = v && v[1] < 1 / 3;
    springData[3 * i + 1].push(shown ? 100 * v[0] : null);
    springData[3 * i + 2].push(shown ? 100 * (v[0] + 2 * v[1]) : null);
    springData[3 * i + 3].push(shown ? 100 * (v[0] - 2 * v[1]) : null);
  });
  trim(springData);
}

function appendLoad(p) {
  const shown = Number.isFinite(p.sigma) && p.sigma < 2000;
  loadData[0].push(p.unix_ms / 1000);
  loadData[1].push(shown ? p.value : null);
  loadData[2].push(shown ? p.value + 2 * p.sigma : null);
  loadData[3].push(shown ? p.value - 2 * p.sigma : null);
  trim(loadData);
}

function trim(data) {
  const cut = data[0].length ? data[0][data[0].length - 1] - rangeS : 0;
  let n = 0;
  while (n < data[0].length && data[0][n] < cut) n++;
  if (n) for (const a of data) a.splice(0, n);
}

function onState(s) {
  state = s;
  lastMessageMs = Date.now();
  render();
  if (s.point && springChart) {
    appendSpring(s.point);
    appendLoad(s.point.load);
    springChart.setData(springData);
    loadChart.setData(loadData);
  }
}

// Stale is shown as stale: no message for 2 s, or the server says the data stopped.
function watchStaleness() {
  const silent = Date.now() - lastMessageMs > STALE_AFTER_MS;
  const stale = silent || !state || state.stale;
  document.body.classList.toggle("stale", stale);
  document.body.dataset.stale = stale ? "true" : "false";
  $("link").textContent = silent ? "STALE: no connection to the edge PC" : (state && state.stale ? "STALE: no data from the screen" : "live");
}

async function refreshSession() {
  session = await api("/api/session");
  $("login").hidden = !!session.user;
  $("who").hidden = !session.user;
  $("logout").hidden = !session.user;
  $("who").textContent = session.user ? "operator " + session.user : "";
  if (state) renderAlarms();
}

$("login").onsubmit = async (ev) => {
  ev.preventDefault();
  try {
    await api("/api/login", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ user: $("user").value, password: $("password").value }) });
    $("password").value = "";
  } catch (e) { alert("Login refused"); }
  await refreshSession();
};
$("logout").onclick = async () => {
  await api("/api/logout", { method: "POST", headers: { "X-CSRF-Token": session.csrf || "" } });
  await refreshSession();
};

async function start() {
  await refreshSession();
  onState(await api(onScreen("/api/state")));
  initCharts(await api(onScreen("/api/history?since=" + (Date.now() - HOUR_S * 1000))));
  const events = new EventSource(onScreen("/api/events"));
  events.addEventListener("state", (ev) => onState(JSON.parse(ev.data)));
  setInterval(watchStaleness, 100);
  await refreshPicker();
  setInterval(() => refreshPicker().catch((e) => window.__errors.push(String(e))), 2000);
}

// The plant PC's screens, each with its worst alarm (ISA-101: the priority shown as text as
// well as colour); hidden when the HMI shows one screen. Choosing one opens its page.
async function refreshPicker() {
  const screens = await api("/api/screens");
  const picker = $("screen-picker");
  picker.hidden = screens.length < 2;
  if (picker.hidden) return;
  const shown = state ? state.screen : SCREEN;
  picker.textContent = "";
  for (const s of screens) {
    const label = s.name + (s.worst_priority !== "none" ? " · " + s.worst_priority.toUpperCase() : "") + (s.stale ? " · stale" : "");
    const o = el("option", "prio-" + s.worst_priority, label);
    o.value = s.name;
    o.dataset.priority = s.worst_priority;
    o.selected = s.name === shown;
    picker.appendChild(o);
  }
}
$("screen-picker").onchange = (ev) => { location.search = "?screen=" + encodeURIComponent(ev.target.value); };
start().catch((e) => { window.__errors.push(String(e)); $("link").textContent = "error: " + e.message; });
