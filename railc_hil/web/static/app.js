// The fleet page: one card per arm, live from /events (server-sent events; the messages are
// described in railc_hil/web/hub.py). Text from robots is set as textContent, never as HTML.
"use strict";

// key -> {head, passes: Map(iteration -> pass), trace, card, dirty (its head and passes changed),
// live (its live samples or its state did), liveDrawn (performance.now() of its live charts' last drawing)}
const arms = new Map();
// The live charts of a card are redrawn at most this often (ms): samples come at 50 Hz per arm, and
// twenty arms' charts redrawn on every frame kept the browser behind by seconds (bench/bench_fleet.py).
const LIVE_PERIOD = 250;
let connected = false;  // a snapshot came: until then the page says "connecting…", never "0 arms"
// What reached the page and when (ms since the epoch): tests and bench/bench_fleet.py read it.
window.railcSeen = [];   // {key, run, iteration, received}
window.railcDrawn = [];  // {key, run, iteration, drawn}: when its card was redrawn with it

function arm(key) {
  let a = arms.get(key);
  if (!a) {
    a = {head: null, passes: new Map(), trace: null, card: null, dirty: true, live: true, liveDrawn: -Infinity,
         undrawn: []};
    arms.set(key, a);
  }
  return a;
}

function setHead(a, head) {
  if (a.head && a.head.run !== head.run) { a.passes.clear(); a.trace = null; }
  a.head = head;
  a.dirty = a.live = true;
}

function apply(message) {
  if (message.type === "snapshot" || message.type === "watcher") setLosses(message);
  if (message.type === "snapshot") {
    connected = true;
    setLink("live");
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
      a.trace = {run: message.run, iteration: message.iteration, t: [], q: [], e: [], u: []};
    }
    for (const field of ["t", "q", "e", "u"]) a.trace[field].push(...message[field]);
    a.live = true;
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
  card.innerHTML = '<header><a class="name"></a><span class="state"></span><span class="where"></span>'
    + '<span class="seen"></span><span class="skew"></span></header><ul class="alerts"></ul><div class="charts"><div class="chart passes"></div>'
    + '<div class="chart e"></div><div class="chart q"></div><div class="chart u"></div></div>';
  card.dataset.key = key;
  return card;
}

let later = null;  // the timer of a drawing that LIVE_PERIOD put off
function draw() {
  scheduled = false;
  const list = document.getElementById("arms");
  const sorted = [...arms.values()].filter((a) => a.head).sort(order);
  const now = performance.now();
  let putOff = false;
  sorted.forEach((a, k) => {
    if (!a.card) a.card = makeCard(a.head.key);
    if (list.children[k] !== a.card) list.insertBefore(a.card, list.children[k] || null);
    if (a.dirty) {
      a.dirty = false;
      renderCard(a);
      const drawn = Date.now();
      for (const s of a.undrawn) window.railcDrawn.push({...s, drawn});
      a.undrawn = [];
    }
    if (a.live && now - a.liveDrawn < LIVE_PERIOD) putOff = true;
    else if (a.live) {
      a.live = false;
      a.liveDrawn = now;
      const card = a.card;
      drawLive({q: card.querySelector(".q"), e: card.querySelector(".e"), u: card.querySelector(".u")}, a.head, a.trace,
               CARD_CHART);
      card.querySelector(".seen").textContent = seenText(a.head, a.trace);
    }
  });
  if (putOff && later === null) later = setTimeout(() => { later = null; schedule(); }, LIVE_PERIOD);
  const placeholder = document.getElementById("placeholder");
  placeholder.hidden = connected && sorted.length > 0;
  placeholder.textContent = connected ? "no arms yet: waiting for a robot's telemetry" : "connecting…";
  document.getElementById("count").textContent = !sorted.length ? "" : `${sorted.length} arm${sorted.length === 1 ? "" : "s"}, `
    + `${sorted.filter((a) => a.head.alert_count > 0).length} with alerts, `
    + `${sorted.filter((a) => a.head.alive === false).length} gone`;
}

function renderCard(a) {
  const h = a.head, card = a.card;
  const name = card.querySelector(".name");
  name.textContent = h.key;
  name.href = `/arm.html?robot=${encodeURIComponent(h.robot)}&arm=${encodeURIComponent(h.arm)}`;
  const state = card.querySelector(".state");
  state.textContent = stateText(h);
  state.className = "state " + (h.alive === false ? "gone" : h.state || "");
  card.querySelector(".where").textContent = `run ${h.run ?? "-"}  pass ${h.iteration ?? "-"}`;
  card.querySelector(".seen").textContent = seenText(h, a.trace);  // again with the live charts, as samples come
  card.querySelector(".skew").textContent = skewText(h.clock_skew);
  card.classList.toggle("alerting", h.error_count > 0);
  card.classList.toggle("warned", h.alert_count > 0 && !(h.error_count > 0));
  card.querySelector(".alerts").replaceChildren(...h.alerts.map((text) => {
    const li = document.createElement("li");
    li.textContent = text;
    if (text.startsWith("WARNING")) li.className = "warning";
    return li;
  }));
  const passes = [...a.passes.values()].sort((p, q) => p.iteration - q.iteration);
  drawPasses(card.querySelector(".passes"), passes, h.joints, "max |e| per pass", CARD_CHART);
}

const CARD_CHART = 150;  // px, a card chart's plot and axes

// What this watcher lost (hub.py: its inbox dropped the oldest messages of a flood; arms forgotten
// for room): said, never hidden, so a quiet page is not taken for a quiet fleet.
function setLosses(message) {
  const losses = document.getElementById("losses");
  const parts = [];
  if (message.dropped > 0) parts.push(`${message.dropped} message${message.dropped === 1 ? "" : "s"} dropped`);
  if (message.forgotten > 0) parts.push(`${message.forgotten} arm${message.forgotten === 1 ? "" : "s"} forgotten for room`);
  losses.hidden = parts.length === 0;
  losses.textContent = parts.length ? `this watcher fell behind: ${parts.join(", ")}` : "";
}

// A robot's clock off this machine's (hub.py's clock_skew, s): a warning; the order comes from its sequence.
function skewText(skew) {
  if (skew === null || skew === undefined) return "";
  return `WARNING clock ${Math.round(Math.abs(skew))} s ${skew > 0 ? "ahead" : "behind"}`;
}

// The badge: "live" once a snapshot came, "reconnecting…" while the stream is down.
function setLink(what) {
  const status = document.getElementById("link");
  status.textContent = what;
  status.className = what === "live" ? "live" : "down";
}

// The stream: EventSource reconnects by itself after a dropped connection, but not after an
// HTTP error (a server still waiting for its router answers 503): then it is opened again here.
function connect() {
  const source = new EventSource("/events");
  source.onerror = () => {
    if (connected) setLink("reconnecting…");
    if (source.readyState === EventSource.CLOSED) setTimeout(connect, 1000);
  };
  source.onmessage = (event) => apply(JSON.parse(event.data));
  schedule();
}

window.addEventListener("resize", () => { for (const a of arms.values()) a.dirty = a.live = true; schedule(); });
connect();
