// The fleet page: one card per arm, live from /events (server-sent events; the messages are
// described in railc_hil/web/hub.py). Text from robots is set as textContent, never as HTML.
"use strict";

const arms = new Map(); // key -> {head, passes: Map(iteration -> pass), trace, card, dirty}
// What reached the page and when (ms since the epoch): tests and bench/bench_fleet.py read it.
window.railcSeen = [];   // {key, run, iteration, received}
window.railcDrawn = [];  // {key, run, iteration, drawn}: when its card was redrawn with it

function arm(key) {
  let a = arms.get(key);
  if (!a) {
    a = {head: null, passes: new Map(), trace: null, card: null, dirty: true, undrawn: []};
    arms.set(key, a);
  }
  return a;
}

function setHead(a, head) {
  if (a.head && a.head.run !== head.run) { a.passes.clear(); a.trace = null; }
  a.head = head;
  a.dirty = true;
}

function apply(message) {
  if (message.type === "snapshot") {
    arms.clear();
    document.getElementById("arms").replaceChildren();
    for (const s of message.arms) {
      const a = arm(s.key);
      setHead(a, s);
      for (const p of s.passes) a.passes.set(p.iteration, p);
      a.trace = s.trace;
    }
  } else if (message.type === "arm") {
    setHead(arm(message.arm.key), message.arm);
  } else if (message.type === "pass") {
    const a = arm(message.key);
    if (a.head && a.head.run !== message.run) return;
    a.passes.set(message.pass.iteration, message.pass);
    const seen = {key: message.key, run: message.run, iteration: message.pass.iteration, received: Date.now()};
    window.railcSeen.push(seen);
    a.undrawn.push(seen);
    a.dirty = true;
  } else if (message.type === "samples") {
    const a = arm(message.key);
    if (!a.trace || a.trace.run !== message.run || a.trace.iteration !== message.iteration) {
      a.trace = {run: message.run, iteration: message.iteration, t: [], e: []};
    }
    a.trace.t.push(...message.t);
    a.trace.e.push(...message.e);
    a.dirty = true;
  }
  schedule();
}

let scheduled = false;
function schedule() {
  if (!scheduled) { scheduled = true; requestAnimationFrame(draw); }
}

function order(a, b) {
  const h = (x) => x.head;  // error alerts first, then warnings, then gone arms
  const rank = (x) => (h(x).error_count > 0 ? 0 : h(x).alert_count > 0 ? 1 : h(x).alive === false ? 2 : 3);
  return rank(a) - rank(b) || a.head.key.localeCompare(b.head.key);
}

function makeCard(key) {
  const card = document.createElement("section");
  card.className = "card";
  card.innerHTML = '<header><a class="name"></a><span class="state"></span><span class="where"></span></header>'
    + '<ul class="alerts"></ul><div class="charts"><canvas class="passes"></canvas><canvas class="trace"></canvas></div>';
  card.dataset.key = key;
  return card;
}

function draw() {
  scheduled = false;
  const list = document.getElementById("arms");
  const sorted = [...arms.values()].filter((a) => a.head).sort(order);
  sorted.forEach((a, k) => {
    if (!a.card) a.card = makeCard(a.head.key);
    if (list.children[k] !== a.card) list.insertBefore(a.card, list.children[k] || null);
    if (!a.dirty) return;
    a.dirty = false;
    renderCard(a);
    const now = Date.now();
    for (const s of a.undrawn) window.railcDrawn.push({...s, drawn: now});
    a.undrawn = [];
  });
  document.getElementById("count").textContent = `${sorted.length} arms, `
    + `${sorted.filter((a) => a.head.alert_count > 0).length} with alerts, `
    + `${sorted.filter((a) => a.head.alive === false).length} gone`;
}

function renderCard(a) {
  const h = a.head, card = a.card;
  const name = card.querySelector(".name");
  name.textContent = h.key;
  name.href = `/arm.html?robot=${encodeURIComponent(h.robot)}&arm=${encodeURIComponent(h.arm)}`;
  const state = card.querySelector(".state");
  state.textContent = h.alive === false ? `GONE (${h.state || "?"})` : (h.state || "?");
  state.className = "state " + (h.alive === false ? "gone" : h.state || "");
  card.querySelector(".where").textContent = `run ${h.run ?? "-"}  pass ${h.iteration ?? "-"}`;
  card.classList.toggle("alerting", h.error_count > 0);
  card.classList.toggle("warned", h.alert_count > 0 && !(h.error_count > 0));
  card.querySelector(".alerts").replaceChildren(...h.alerts.map((text) => {
    const li = document.createElement("li");
    li.textContent = text;
    if (text.startsWith("WARNING")) li.className = "warning";
    return li;
  }));
  drawPasses(card.querySelector(".passes"), [...a.passes.values()].sort((p, q) => p.iteration - q.iteration), h.joints);
  drawTrace(card.querySelector(".trace"), a.trace, h.joints);
}

function drawPasses(canvas, passes, joints) {
  const x = passes.map((p) => p.iteration);
  const n = Math.max(0, ...passes.map((p) => (p.max ? p.max.length : 0)));
  railcChart(canvas, {
    log: true, points: true, integerX: true, xLabel: "pass", yLabel: `max |e_j| (${positionUnits(joints)})`,
    series: jointSeries(joints, n, x, (j) => passes.map((p) => (p.max ? p.max[j] : null))),
  });
}

function drawTrace(canvas, trace, joints) {
  const t = trace ? trace.t : [];
  const n = trace && trace.e.length ? trace.e[0].length : 0;
  railcChart(canvas, {
    xLabel: "t (s)", yLabel: trace ? `e(t), pass ${trace.iteration} (live)` : "e(t) (live)",
    empty: "no live samples yet",
    series: jointSeries(joints, n, t, (j) => (trace ? trace.e.map((e) => e[j]) : [])),
  });
}

function connect() {
  const status = document.getElementById("link");
  const source = new EventSource("/events");
  source.onopen = () => { status.textContent = "live"; status.className = "live"; };
  source.onerror = () => { status.textContent = "reconnecting"; status.className = "down"; };
  source.onmessage = (event) => apply(JSON.parse(event.data));
}

window.addEventListener("resize", () => { for (const a of arms.values()) a.dirty = true; schedule(); });
connect();
