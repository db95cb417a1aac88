// One arm's page: its runs from history (/api/runs, /api/run: the robot's store, its history
// server or a router's storage answer), and its live state and e(t) from /events.
"use strict";

const params = new URLSearchParams(location.search);
const robot = params.get("robot"), armName = params.get("arm"), key = `${robot}/${armName}`;
let head = null, shownRun = null, shownJoints = null, passes = new Map(), trace = null;
let runs = [];

function text(id, value) { document.getElementById(id).textContent = value; }

async function getJSON(url) {
  const reply = await fetch(url);
  if (!reply.ok) throw new Error(`${url}: ${reply.status} ${await reply.text()}`);
  return reply.json();
}

function headerRow(names) {
  const tr = document.createElement("tr");
  for (const label of ["pass", "status", ...names.map((n) => `max |e| ${n}`), ...names.map((n) => `rms e ${n}`),
                       "reason"]) {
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
    option.textContent = `${r.id} (${r.created_at}, ${r.law}, ${r.iterations} passes, ${r.status})`;
    return option;
  }));
  const current = head && head.run !== null ? head.run : runs.length ? runs[runs.length - 1].id : null;
  if (current !== null) { select.value = current; await loadRun(Number(current)); }
  else text("runinfo", "no stored run answers for this arm");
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
  const x = sorted.map((p) => p.iteration);
  const joints = shownJoints;
  const n = Math.max(0, ...sorted.map((p) => p.max.length));
  railcChart(document.getElementById("passes"), {
    log: true, points: true, integerX: true, xLabel: "pass",
    yLabel: `max |e_j| per pass (${positionUnits(joints)}), run ${shownRun ?? "-"}`,
    series: jointSeries(joints, n, x, (j) => sorted.map((p) => p.max[j])),
  });
  const live = head && head.run === shownRun ? head.joints : null;
  railcChart(document.getElementById("trace"), {
    xLabel: "t (s)", yLabel: trace ? `e(t), pass ${trace.iteration} (live)` : "e(t) (live)", empty: "no live samples",
    series: jointSeries(live, trace && trace.e.length ? trace.e[0].length : 0, trace ? trace.t : [],
                        (j) => (trace ? trace.e.map((e) => e[j]) : [])),
  });
  const names = joints ? joints.map((j) => j.name) : Array.from({length: n}, (_, j) => `j${j + 1}`);
  document.querySelector("#table thead").replaceChildren(headerRow(names));
  const cell = (v) => { const td = document.createElement("td"); td.textContent = v; return td; };
  const num = (v) => (v === null || v === undefined ? "-" : v.toExponential(2));
  document.querySelector("#table tbody").replaceChildren(...sorted.map((p) => {
    const tr = document.createElement("tr");
    if (p.status !== "completed") tr.className = "aborted";
    tr.append(cell(p.iteration), cell(p.status), ...p.max.map((v) => cell(num(v))),
              ...p.rms.map((v) => cell(num(v))), cell(p.reason || ""));
    return tr;
  }));
  text("runinfo", `${sorted.length} passes`);
}

function showHead(h) {
  head = h;
  text("name", key);
  const state = document.getElementById("state");
  state.textContent = h.alive === false ? `GONE (${h.state || "?"})` : (h.state || "?");
  state.className = "state " + (h.alive === false ? "gone" : h.state || "");
  text("where", `run ${h.run ?? "-"}  pass ${h.iteration ?? "-"}`);
  document.getElementById("alerts").replaceChildren(...h.alerts.map((t) => {
    const li = document.createElement("li"); li.textContent = t;
    if (t.startsWith("WARNING")) li.className = "warning";
    return li;
  }));
}

function apply(m) {
  if (m.type === "snapshot") {
    const mine = m.arms.find((a) => a.key === key);
    if (mine) { showHead(mine); trace = mine.trace; }
    if (shownRun === null) loadRuns();
  } else if (m.type === "arm" && m.arm.key === key) {
    const newRun = head && m.arm.run !== head.run;
    showHead(m.arm);
    if (newRun) loadRuns();
  } else if (m.type === "pass" && m.key === key && m.run === shownRun) {
    passes.set(m.pass.iteration, m.pass);
  } else if (m.type === "samples" && m.key === key) {
    if (!trace || trace.run !== m.run || trace.iteration !== m.iteration) trace = {run: m.run, iteration: m.iteration, t: [], e: []};
    trace.t.push(...m.t); trace.e.push(...m.e);
  } else return;
  requestAnimationFrame(draw);
}

text("name", key);
document.getElementById("runs").addEventListener("change", (e) => loadRun(Number(e.target.value)));
const source = new EventSource("/events");
const link = document.getElementById("link");
source.onopen = () => { link.textContent = "live"; link.className = "live"; };
source.onerror = () => { link.textContent = "reconnecting"; link.className = "down"; };
source.onmessage = (event) => apply(JSON.parse(event.data));
