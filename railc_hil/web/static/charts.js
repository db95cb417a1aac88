// The web view's charts, drawn by uPlot (static/uPlot.iife.min.js, vendored by scripts/vendor-web,
// nothing fetched from elsewhere). What this adds to it: a series per joint named as the run's
// descriptor names it, one y scale and axis per unit (the first on the left, a second on the right:
// rad and m, N·m and N), the unit on every axis, one tick format, colours a colour-blind reader
// tells apart (Okabe-Ito) with a dash per joint as well, and the times the pages print.
"use strict";

const JOINT_COLORS = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000"];
const JOINT_DASHES = [[], [7, 3], [2, 2], [9, 3, 2, 3]];
const AXIS_FONT = "12px sans-serif";
const measure = document.createElement("canvas").getContext("2d");

// The labels of one axis's ticks in one format: fixed-point, or the exponent form where the
// largest tick is below 0.01 or from 10^4 up, with the fewest digits that label every tick exactly
// (a tick uPlot filtered out is null: no label).
function tickLabels(splits) {
  const finite = splits.filter(Number.isFinite);
  const big = Math.max(0, ...finite.map(Math.abs));
  const exponent = big > 0 && (big < 1e-2 || big >= 1e4);
  const step = finite.length > 1 ? Math.abs(finite[1] - finite[0]) : big || 1;
  for (let digits = 0; digits < 8; digits++) {
    const labels = splits.map((v) => (v === null ? "" : v === 0 ? "0"
      : exponent ? v.toExponential(digits).replace("e+", "e") : v.toFixed(digits)));
    if (splits.every((v, k) => v === null || Math.abs(Number(labels[k]) - v) <= step * 1e-6)) return labels;
  }
  return splits.map((v) => (v === null ? "" : v.toExponential(3)));
}

// Whole decades around every value of ``ys`` (one decade at least): the range of each log scale of
// a chart, the same for all its units, so that its left and right axes line up with one grid.
function decadeSpan(ys) {
  let min = Infinity, max = -Infinity;
  for (const y of ys) for (const v of y) if (v !== null) { min = Math.min(min, v); max = Math.max(max, v); }
  if (!Number.isFinite(min)) return [1e-3, 1];
  const lo = Math.floor(Math.log10(min) + 1e-9), hi = Math.max(lo + 1, Math.ceil(Math.log10(max) - 1e-9));
  return [10 ** lo, 10 ** hi];
}

// Decades for a log axis (of decadeSpan): every decade, or every k-th where there are more than six.
function decadeSplits(u, axis, min, max) {
  const lo = Math.round(Math.log10(min)), hi = Math.round(Math.log10(max));
  const every = Math.max(1, Math.ceil((hi - lo) / 6));
  const out = [];
  for (let d = lo; d <= hi; d += every) out.push(10 ** d);
  return out;
}

// An axis's size across it (px): its widest tick label, the tick and the gap.
function axisSize(u, values, axis) {
  if (u.axes[axis].side % 2 === 0) return 26;  // the x axis: one line of text
  measure.font = AXIS_FONT;
  const widest = Math.max(0, ...(values || []).map((v) => measure.measureText(v).width));
  return Math.ceil(widest) + 16;
}

// One series per joint: ``joints`` from the run's descriptor ([{name, units}], null until it came),
// else j1..jn for the n value columns there are; ``unit`` picks the joint's unit ("position", "command").
function jointSeries(joints, n, unit) {
  const count = joints ? joints.length : n;
  return Array.from({length: count}, (_, j) => ({
    name: joints ? joints[j].name : `j${j + 1}`,
    unit: joints ? joints[j].units[unit] : "SI units",
    color: JOINT_COLORS[j % JOINT_COLORS.length],
    dash: JOINT_DASHES[j % JOINT_DASHES.length],
  }));
}

// Draw spec into box (a div), making its uPlot once and giving it new data after; a new shape
// (other joints, units or scale) makes it anew. spec: {title, quantity (the y axes' name), xLabel,
// log, points, integerX, height, series (jointSeries), x: [...], ys: [[...] per series], empty}.
// The uPlot is box.railcChart (tests read its axes from there).
function railcChart(box, spec) {
  const units = [...new Set(spec.series.map((s) => s.unit))];
  const shape = JSON.stringify([units, spec.series.map((s) => s.name), !!spec.log, spec.quantity, spec.xLabel]);
  const width = Math.max(160, box.clientWidth);
  const values = data(spec);
  let u = box.railcChart;
  if (!u || box.railcShape !== shape) {
    if (u) u.destroy();
    box.railcSpan = {now: decadeSpan(values.slice(1))};  // what the log scales' range reads
    u = box.railcChart = new uPlot(options(spec, units, width, box.railcSpan), values, box);
    box.railcShape = shape;
  } else {
    box.railcSpan.now = decadeSpan(values.slice(1));
    if (u.width !== width) u.setSize({width, height: spec.height});
    u.setData(values);
  }
  u.root.querySelector(".u-title").textContent = spec.title;
  let note = box.querySelector(".empty");
  if (!note) { note = document.createElement("div"); note.className = "empty"; box.append(note); }
  note.textContent = spec.x.length ? "" : spec.empty || "no data yet";
}

function data(spec) {
  const usable = (v) => (v !== null && Number.isFinite(v) && (!spec.log || v > 0) ? v : null);
  return [spec.x, ...spec.ys.map((y) => y.map(usable))];
}

function options(spec, units, width, span) {
  const scales = {x: {time: false, range: xRange}};
  for (const unit of units) scales[unit] = spec.log ? {distr: 3, log: 10, range: () => span.now} : {range: linearRange};
  const axis = {font: AXIS_FONT, labelFont: AXIS_FONT, labelSize: 16, labelGap: 0, gap: 4, ticks: {size: 5}, size: axisSize};
  const none = (u, splits) => (u.data[0].length ? null : splits.map(() => ""));  // no data: no made-up scale
  const axes = [{...axis, label: spec.xLabel, space: 60, values: (u, splits) => none(u, splits) || tickLabels(splits),
                 ...(spec.integerX ? {incrs: [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000]} : {})}];
  units.forEach((unit, k) => axes.push({
    ...axis, scale: unit, side: k === 0 ? 3 : 1, grid: {show: k === 0}, label: `${spec.quantity} (${unit})`,
    space: 20,  // px between ticks at least: three or more on a card's short chart (uPlot's 30 left one at times)
    values: (u, splits) => none(u, splits)
      || (spec.log ? splits.map((v) => (v === null ? "" : v.toExponential(0).replace("e+", "e"))) : tickLabels(splits)),
    ...(spec.log ? {splits: decadeSplits} : {}),
  }));
  const series = [{label: spec.xLabel}, ...spec.series.map((s) => ({
    label: `${s.name} (${s.unit})`, scale: s.unit, stroke: s.color, dash: s.dash, width: 1.5, spanGaps: false,
    points: {show: !!spec.points, size: 5, fill: s.color},
  }))];
  return {
    title: spec.title, width, height: spec.height, scales, axes, series,
    padding: [8, units.length > 1 ? 4 : 22, 0, 4],  // room for the last x tick's label where no right axis is
    legend: {live: false, markers: {dash: (u, i) => (u.series[i].dash && u.series[i].dash.length ? "dashed" : "solid")}},
    cursor: {points: {size: 6}},
  };
}

// The x scale's range: the data's (sorted), one unit wide around a single point (uPlot's own
// guess for one point is [x, x + 100]).
function xRange(u) {
  const x = u.data[0];
  if (!x.length) return [0, 1];
  const lo = x[0], hi = x[x.length - 1];
  return lo === hi ? [lo - 0.5, hi + 0.5] : [lo, hi];
}

// A linear scale's range: the data's, 5 % wider, and 0 +- 1 (or v +- |v|) for a flat series.
function linearRange(u, lo, hi) {
  if (lo === null) return [-1, 1];
  if (hi - lo < 1e-12 * Math.max(1, Math.abs(hi))) { const d = Math.abs(lo) || 1; return [lo - d, hi + d]; }
  const pad = (hi - lo) * 0.05;
  return [lo - pad, hi + pad];
}

// A time as this browser's local wall clock, to the second: "2026-12-22 11:18:06".
function formatTime(date) {
  const two = (n) => String(n).padStart(2, "0");
  return `${date.getFullYear()}-${two(date.getMonth() + 1)}-${two(date.getDate())} `
    + `${two(date.getHours())}:${two(date.getMinutes())}:${two(date.getSeconds())}`;
}

// When an arm last spoke, as the robot's clock has it (s since the epoch, or null): its newest
// status, or, in a running pass, that pass's start plus the newest live sample's t.
function lastSeen(head, trace) {
  if (head.time === null || head.time === undefined) return null;
  const current = trace && head.state === "running" && trace.run === head.run && trace.iteration === head.iteration;
  return head.time + (current && trace.t.length ? trace.t[trace.t.length - 1] : 0);
}

// The state badge: an arm whose telemetry is gone says so.
function stateText(head) {
  return head.alive === false ? `GONE (${head.state || "?"})` : head.state || "?";
}

// Shown unless the arm is known to be alive: gone, or seen only in a router's storage (a watcher
// that started after the robot stopped gets its last status but no alive token).
function seenText(head, trace) {
  if (head.alive === true) return "";
  const seen = lastSeen(head, trace);
  return seen === null ? (head.alive === false ? "last seen: unknown" : "") : `last seen ${formatTime(new Date(seen * 1000))}`;
}

// The three charts of a pass's live samples (q, e and the command u after limits), from ``trace``
// ({run, iteration, t, q, e, u}) of ``head``'s arm; ``boxes`` {q, e, u}.
function drawLive(boxes, head, trace, height) {
  const live = trace && head.alive !== false && head.state === "running" && trace.run === head.run
    && trace.iteration === head.iteration;
  const when = trace ? `pass ${trace.iteration}${live ? " (live)" : ""}` : "";
  const n = trace && trace.e.length ? trace.e[0].length : 0;
  const command = head.command_mode === "velocity" ? "velocity command" : head.command_mode === "torque" ? "torque" : "command";
  for (const [field, title, quantity, unit] of [["q", "position q(t)", "q", "position"], ["e", "error e(t)", "e", "position"],
                                               ["u", `${command} u(t)`, "u", "command"]]) {
    const series = jointSeries(head.joints, n, unit);
    railcChart(boxes[field], {
      title: `${title}${when ? ", " + when : ""}`, quantity, xLabel: "t (s)", height, series,
      x: trace ? trace.t : [], ys: series.map((_, j) => (trace ? trace[field].map((row) => row[j]) : [])),
      empty: "no live samples",
    });
  }
}

// The chart of max |e_j| per pass (log scale) of ``passes`` (sorted), the joints of ``joints``.
function drawPasses(box, passes, joints, title, height) {
  const n = Math.max(0, ...passes.map((p) => (p.max ? p.max.length : 0)));
  const series = jointSeries(joints, n, "position");
  railcChart(box, {
    title, quantity: "max |e|", xLabel: "pass", log: true, points: true, integerX: true, height, series,
    x: passes.map((p) => p.iteration), ys: series.map((_, j) => passes.map((p) => (p.max ? p.max[j] : null))),
    empty: "no pass ended yet",
  });
}
