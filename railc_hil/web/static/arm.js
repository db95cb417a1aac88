// One arm's page: its runs from history (/api/runs, /api/run: the robot's store, its history
// server or a router's storage answer), and its live state, q(t), e(t) and u(t) from /events.
"use strict";

const params = new URLSearchParams(location.search);
const robot = params.get("robot"), armName = params.get("arm"), key = `${robot}/${armName}`;
let head = null, shownRun = null, shownJoints = null, passes = new Map(), trace = null;
let runs = null;  // the stored runs, once /api/runs answered
let seenPasses = [];  // the current run's passes as the live view has them (the snapshot's)

function text(id, value) { document.getElementById(id).textContent = value; }

async function getJSON(url) {
  const reply = await fetch(url);
  if (!reply.ok) throw new Error(`${url}: ${reply.status} ${await reply.text()}`);
  return reply.json();
}

// The table's columns per joint, each with its unit: ``joints`` from the run's descriptor, or j1..jn.
function headerRow(joints, n) {
  const series = jointSeries(joints, n, "position"), commands = jointSeries(joints, n, "command");
  const tr = document.createElement("tr");
  for (const label of ["pass", "status", ...series.map((s) => `max |e| ${s.name} (${s.unit})`),
                       ...series.map((s) => `rms e ${s.name} (${s.unit})`),
                       ...commands.map((s) => `peak |u| ${s.name} (${s.unit})`),
                       ...series.map((s) => `saturated ${s.name}`), "reason"]) {
    const th = document.createElement("th"); th.textContent = label; tr.append(th);
  }
  return tr;
}

async function loadRuns() {
  runs = await getJSON(`/api/runs?robot=${encodeURIComponent(robot)}&arm=${encodeURIComponent(armName)}`);
  const select = document.getElementById("runs");
  select.replaceChildren(...runs.map((r) => {
    const option = document.createElement("option");
    option.value = r.id;
    option.textContent = `${r.id} (${runTime(r.created_at)}, ${r.law}, ${r.iterations} passes, ${r.status})`;
    return option;
  }));
  select.hidden = !runs.length;
  if (!runs.length) {  // its robot gone, no history server or storage: what the live view saw of its run
    shownRun = head ? head.run : null;
    shownJoints = head ? head.joints : null;
    passes = new Map(seenPasses.map((p) => [p.iteration, p]));
    draw();
    return;
  }
  const current = head && head.run !== null ? head.run : runs[runs.length - 1].id;
  select.value = current;
  await loadRun(Number(current));
}

// A run's start (ISO 8601 from the store, microseconds and offset) as local time to the second.
function runTime(iso) {
  const date = new Date(String(iso).replace(/(\.\d{3})\d+/, "$1"));
  return Number.isNaN(date.getTime()) ? String(iso) : formatTime(date);
}

async function loadRun(run) {
  shownRun = run;
  const info = runs.find((r) => r.id === run);
  shownJoints = info && info.descriptor ? info.descriptor.joints : null;
  passes = new Map();
  const list = await getJSON(`/api/run?robot=${encodeURIComponent(robot)}&arm=${encodeURIComponent(armName)}&run=${run}`);
  for (const p of list) passes.set(p.iteration, p);
  draw();
}

function draw() {
  const sorted = [...passes.values()].sort((p, q) => p.iteration - q.iteration);
  const joints = shownJoints;
  const n = Math.max(0, ...sorted.map((p) => p.max.length));
  if (shownRun !== null) {
    drawPasses(document.getElementById("passes"), sorted, joints, `max |e| per pass, run ${shownRun}`, WIDE_CHART);
  }
  drawLive({q: document.getElementById("q"), e: document.getElementById("e"), u: document.getElementById("u")},
           head || {joints: shownJoints}, trace, LIVE_CHART);
  document.querySelector("#table thead").replaceChildren(headerRow(joints, n));
  const cell = (v) => { const td = document.createElement("td"); td.textContent = v; return td; };
  const num = (v) => (v === null || v === undefined ? "-" : v.toExponential(2));
  const cells = (values, format) => Array.from({length: n}, (_, j) => cell(values && j < values.length ? format(values[j]) : "-"));
  document.querySelector("#table tbody").replaceChildren(...sorted.map((p) => {
    const tr = document.createElement("tr");
    if (p.status !== "completed") tr.className = "aborted";
    tr.append(cell(p.iteration), cell(p.status), ...cells(p.max, num), ...cells(p.rms, num), ...cells(p.peak_u, num),
              ...cells(p.saturated, (v) => (v === null ? "-" : String(v))), cell(p.reason || ""));
    return tr;
  }));
  text("runinfo", runs === null ? "loading the stored runs…" : runs.length ? `${sorted.length} passes`
    : `no stored run answers for this arm (its robot, a history server or a storage would); ${sorted.length} passes`
      + " seen live");
}

const WIDE_CHART = 240, LIVE_CHART = 200;  // px, the charts' plot and axes

function showHead(h) {
  head = h;
  text("name", key);
  const state = document.getElementById("state");
  state.textContent = stateText(h);
  state.className = "state " + (h.alive === false ? "gone" : h.state || "");
  text("where", `run ${h.run ?? "-"}  pass ${h.iteration ?? "-"}`);
  text("seen", seenText(h, trace));
  document.getElementById("alerts").replaceChildren(...h.alerts.map((t) => {
    const li = document.createElement("li"); li.textContent = t;
    if (t.startsWith("WARNING")) li.className = "warning";
    return li;
  }));
}

function apply(m) {
  if (m.type === "snapshot") {
    link.textContent = "live"; link.className = "live";
    const mine = m.arms.find((a) => a.key === key);
    if (mine) { showHead(mine); trace = mine.trace; seenPasses = mine.passes; }
    if (shownRun === null) loadRuns();
  } else if (m.type === "arm" && m.arm.key === key) {
    const newRun = head && m.arm.run !== head.run;
    showHead(m.arm);
    if (newRun) loadRuns();
  } else if (m.type === "pass" && m.key === key && m.run === shownRun) {
    passes.set(m.pass.iteration, m.pass);
  } else if (m.type === "samples" && m.key === key) {
    if (!trace || trace.run !== m.run || trace.iteration !== m.iteration) {
      trace = {run: m.run, iteration: m.iteration, t: [], q: [], e: [], u: []};
    }
    for (const field of ["t", "q", "e", "u"]) trace[field].push(...m[field]);
  } else return;
  if (!drawing) { drawing = true; requestAnimationFrame(() => { drawing = false; draw(); }); }  // one per frame
}
let drawing = false;

text("name", key);
document.getElementById("runs").addEventListener("change", (e) => loadRun(Number(e.target.value)));
window.addEventListener("resize", () => requestAnimationFrame(draw));  // the charts follow the page's width
const link = document.getElementById("link");
// As on the fleet page: opened again after an HTTP error (a server still waiting for its router).
function connect() {
  const source = new EventSource("/events");
  source.onerror = () => {
    if (link.className === "live") { link.textContent = "reconnecting…"; link.className = "down"; }
    if (source.readyState === EventSource.CLOSED) setTimeout(connect, 1000);
  };
  source.onmessage = (event) => apply(JSON.parse(event.data));
}
connect();
