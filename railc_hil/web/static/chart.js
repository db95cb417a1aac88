// A small line chart on a canvas, linear or log y, for the railc-hil web view (no library,
// nothing fetched from elsewhere). railcChart(canvas, {series, log, xLabel, yLabel, points}):
// series = [{label, color, x: [...], y: [...]}]; values that are null, not finite, or (log)
// not positive are gaps.
"use strict";

function railcChart(canvas, opts) {
  const ratio = window.devicePixelRatio || 1;
  const width = canvas.clientWidth, height = canvas.clientHeight;
  if (canvas.width !== Math.round(width * ratio) || canvas.height !== Math.round(height * ratio)) {
    canvas.width = Math.round(width * ratio);
    canvas.height = Math.round(height * ratio);
  }
  const g = canvas.getContext("2d");
  g.setTransform(ratio, 0, 0, ratio, 0, 0);
  g.clearRect(0, 0, width, height);
  g.font = "11px sans-serif";
  const log = !!opts.log;
  const usable = (v) => v !== null && Number.isFinite(v) && (!log || v > 0);
  const ty = (v) => (log ? Math.log10(v) : v);
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  for (const s of opts.series) {
    for (let k = 0; k < s.x.length; k++) {
      if (!usable(s.y[k])) continue;
      x0 = Math.min(x0, s.x[k]); x1 = Math.max(x1, s.x[k]);
      y0 = Math.min(y0, ty(s.y[k])); y1 = Math.max(y1, ty(s.y[k]));
    }
  }
  const left = 52, right = 8, bottom = 26;
  const labelRight = opts.yLabel ? 16 + g.measureText(opts.yLabel).width : 0;
  const legend = legendRows(g, opts.series, width - right, labelRight);
  const top = 30 + 14 * (legend.length - 1);  // a legend of more rows than one starts the plot lower
  const w = width - left - right, h = height - top - bottom;
  g.strokeStyle = "#999"; g.fillStyle = "#444";
  g.strokeRect(left, top, w, h);
  if (!Number.isFinite(x0)) {
    g.fillText(opts.empty || "no data yet", left + 8, top + 16);
    return;
  }
  if (log) { y0 = Math.floor(y0); y1 = Math.max(Math.ceil(y1), y0 + 1); }
  else if (y1 - y0 < 1e-12) { y0 -= 1; y1 += 1; }
  else { const pad = (y1 - y0) * 0.05; y0 -= pad; y1 += pad; }
  if (x1 === x0) { x0 -= 0.5; x1 += 0.5; }
  const px = (x) => left + ((x - x0) / (x1 - x0)) * w;
  const py = (y) => top + h - ((y - y0) / (y1 - y0)) * h;
  // y ticks: decades on a log scale, about five steps on a linear one
  g.textAlign = "right"; g.textBaseline = "middle";
  const yTicks = [];
  if (log) {
    const step = Math.max(1, Math.ceil((y1 - y0) / 6));
    for (let d = y0; d <= y1; d += step) yTicks.push([d, "1e" + d]);
  } else {
    const step = niceStep((y1 - y0) / 5);  // multiples of step, so 0 is 0 and not 3e-18
    for (let k = Math.ceil(y0 / step); k * step <= y1; k++) yTicks.push([k * step, formatNumber(k * step)]);
  }
  g.strokeStyle = "#e4e4e4";
  for (const [v, label] of yTicks) {
    g.beginPath(); g.moveTo(left, py(v)); g.lineTo(left + w, py(v)); g.stroke();
    g.fillText(label, left - 4, py(v));
  }
  g.textAlign = "center"; g.textBaseline = "top";
  const xStep = opts.integerX ? Math.max(1, niceStep((x1 - x0) / 6)) : niceStep((x1 - x0) / 6);
  for (let k = Math.ceil(x0 / xStep); k * xStep <= x1 + 1e-9; k++) g.fillText(formatNumber(k * xStep), px(k * xStep), top + h + 4);
  if (opts.xLabel) { g.textAlign = "right"; g.fillText(opts.xLabel, left + w, top + h + 14); }
  if (opts.yLabel) { g.textAlign = "left"; g.textBaseline = "bottom"; g.fillText(opts.yLabel, 4, 21); }
  // the series, then a legend
  for (const s of opts.series) {
    g.strokeStyle = s.color; g.fillStyle = s.color; g.lineWidth = 1.5;
    g.beginPath();
    let drawing = false;
    for (let k = 0; k < s.x.length; k++) {
      if (!usable(s.y[k])) { drawing = false; continue; }
      const X = px(s.x[k]), Y = py(ty(s.y[k]));
      if (drawing) g.lineTo(X, Y); else g.moveTo(X, Y);
      drawing = true;
    }
    g.stroke();
    if (opts.points) {
      for (let k = 0; k < s.x.length; k++) {
        if (usable(s.y[k])) { g.beginPath(); g.arc(px(s.x[k]), py(ty(s.y[k])), 2.2, 0, 2 * Math.PI); g.fill(); }
      }
    }
  }
  g.textAlign = "left"; g.textBaseline = "middle"; g.lineWidth = 1;
  legend.forEach((row, r) => {
    for (const {s, x} of row) {
      g.fillStyle = s.color; g.fillRect(x, 14 + 14 * r, 10, 3);
      g.fillStyle = "#333"; g.fillText(s.label, x + 13, 16 + 14 * r);
    }
  });
}

// The legend's entries ({s, x}) in rows, right-aligned at ``right``: the first row right of the
// y label (which ends at ``labelRight``), the entries that do not fit there in rows below it (an
// arm of many joints on a narrow chart).
function legendRows(g, series, right, labelRight) {
  const rows = [[]];
  let x = right - 8;
  for (const s of [...series].reverse()) {
    const width = g.measureText(s.label).width + 22;
    const row = rows[rows.length - 1];
    if (row.length && x - width < (rows.length === 1 ? labelRight : 4)) { rows.push([]); x = right - 8; }
    x -= width;
    rows[rows.length - 1].push({s, x});
  }
  return rows;
}

function niceStep(raw) {
  if (!(raw > 0)) return 1;
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  const f = raw / p;
  return (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * p;
}

function formatNumber(v) {
  if (v === 0) return "0";
  const a = Math.abs(v);
  return a >= 1e4 || a < 1e-2 ? v.toExponential(0) : String(Math.round(v * 1000) / 1000);
}

const JOINT_COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf"];

// One series per joint of an arm, named and coloured: ``joints`` from the run's descriptor
// ([{name, units: {position}}], null until it came), else j1..jn for the n values there are.
function jointSeries(joints, n, x, value) {
  const count = joints ? joints.length : n;
  return Array.from({length: count}, (_, j) => ({
    label: joints ? `${joints[j].name} (${joints[j].units.position})` : `j${j + 1}`,
    color: JOINT_COLORS[j % JOINT_COLORS.length], x, y: value(j),
  }));
}

// The unit of the joints' positions for an axis label: "rad, m" for mixed kinds.
function positionUnits(joints) {
  return joints ? [...new Set(joints.map((j) => j.units.position))].join(", ") : "SI";
}
