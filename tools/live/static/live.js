// servotune live view: server-sent events from /events, plain canvas charts, no library.
"use strict";
const HISTORY_S = 30;
// the labels of tools/session/report.py PARAM_LABELS (the paper's Tables 2-5)
const PARAM_LABELS = {
  inertia_ratio_pct: "Inertia ratio [%]", pos_gain1: "Position loop gain 1 [1/s]",
  spd_gain1: "Speed loop gain 1 [Hz]", spd_int1: "Speed loop integral 1 [ms]",
  trq_filt1: "Torque filter 1 [ms]", pos_gain2: "Position loop gain 2 [1/s]",
  spd_gain2: "Speed loop gain 2 [Hz]", spd_int2: "Speed loop integral 2 [ms]",
  trq_filt2: "Torque filter 2 [ms]", pos_cmd_filter: "Position cmd filter [ms]",
  stiffness: "Stiffness level [-]",
};
// What the page has seen: read by the tests through the browser's debugging protocol.
const live = window.__live = {
  messages: 0, rowMessages: 0, rows: [], windows: [], state: null, epoch: -1,
  firstRowAt: null, lastRowAt: null, reconnects: 0, drawn: 0,
};
let dirty = true;

function $(id) { return document.getElementById(id); }
function fmt(v, d) { return (v === null || v === undefined) ? "-" : Number(v).toFixed(d); }

function onMessage(ev) {
  const msg = JSON.parse(ev.data);
  live.messages += 1;
  if (msg.type === "snapshot" || msg.epoch !== live.epoch) {
    live.rows = [];
    live.windows = [];
    live.epoch = msg.epoch;
    $("windows").tBodies[0].innerHTML = "";
  }
  if (msg.rows && msg.rows.length) {
    const now = performance.now();
    live.rowMessages += 1;
    if (live.firstRowAt === null) live.firstRowAt = now;
    live.lastRowAt = now;
    for (const r of msg.rows) live.rows.push(r);
    const tLast = live.rows[live.rows.length - 1][0];
    let cut = 0;
    while (cut < live.rows.length && live.rows[cut][0] < tLast - HISTORY_S) cut += 1;
    if (cut) live.rows.splice(0, cut);
  }
  const newWindows = msg.type === "snapshot" ? msg.state.windows : msg.windows;
  for (const w of newWindows || []) { live.windows.push(w); addWindowRow(w); }
  live.state = msg.state;
  showState(msg.state);
  dirty = true;
}

function showState(st) {
  $("scenario").textContent = st.name ? `scenario ${st.name} (${st.program}) on ${st.drive}` :
    (st.mode === "replay" ? "replay" : "");
  $("status").textContent = (st.mode === "replay" ? "replay: " : "") + st.state;
  let p = "";
  if (st.max_windows) {
    const k = st.windows ? st.windows.length : live.windows.length;
    p = `${k} of at most ${st.max_windows} windows evaluated`;
    if (st.time_left_s !== null && st.time_left_s !== undefined)
      p += `, at most ${fmt(st.time_left_s, 0)} s left`;
    if (st.drive_s_per_wall_s) p += ` (drive time x${fmt(st.drive_s_per_wall_s, 1)})`;
  }
  if (st.dropped) p += `, ${st.dropped} events dropped`;
  $("progress").textContent = p;
  const finished = String(st.state).startsWith("finished");
  $("stop").disabled = !st.controls || finished;
  $("keepbest").disabled = !st.keep_best || finished;
  if (st.error) $("note").textContent = st.error;
  showParams(st.start_params, st.params);
}

function showParams(start, cur) {
  const body = $("params").tBodies[0];
  if (!start) { body.innerHTML = ""; return; }
  const rows = [];
  for (const k of Object.keys(start)) {
    const changed = cur && cur[k] !== start[k];
    const c = cur ? cur[k] : "-";
    rows.push(`<tr class="${changed ? "changed" : ""}" data-param="${k}"><td class="l">` +
              `${PARAM_LABELS[k] || k}</td><td>${start[k]}</td><td>${c}</td></tr>`);
  }
  const html = rows.join("");
  if (body.innerHTML !== html) body.innerHTML = html;
}

function addWindowRow(w) {
  const m = w.metrics || {};
  const changed = Object.entries(w.changed || {}).map(
    ([k, v]) => `${k} ${v[0]}&rarr;${v[1]}`).join(", ") || "-";
  const tr = document.createElement("tr");
  if (w.guard) tr.className = "guard";
  const why = (w.why || "") + (w.guard ? ` GUARD: ${w.guard}` : "");
  tr.innerHTML = `<td>${w.window}</td><td>${fmt(m.mae_vel, 2)}</td><td>${fmt(m.mae_pos, 2)}</td>` +
    `<td>${fmt(m.zcr, 3)}</td><td>${fmt(m.torque_factor, 2)}</td><td class="l">${w.regime || "-"}</td>` +
    `<td class="l">${changed}</td><td class="why"></td>`;
  // the first line (regime and factors) shown, the rules and the reasons folded under it
  const lines = why.split("\n");
  const details = document.createElement("details");
  const summary = document.createElement("summary");
  summary.textContent = lines[0];
  details.appendChild(summary);
  const rest = document.createElement("div");
  rest.style.whiteSpace = "pre-wrap";
  rest.textContent = lines.slice(1).join("\n");
  details.appendChild(rest);
  tr.lastChild.appendChild(details);
  $("windows").tBodies[0].appendChild(tr);
}

// -- charts -------------------------------------------------------------------------------
const COLORS = ["#1f6fd1", "#e8771a"];
// a grid step of 1, 2 or 5 times a power of ten, near ``raw``
function niceStep(raw) {
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  const f = raw / p;
  return (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * p;
}
function drawChart(canvas, cols) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== w * dpr || canvas.height !== h * dpr) {
    canvas.width = w * dpr; canvas.height = h * dpr;
  }
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  g.fillStyle = "#333"; g.font = "12px sans-serif";
  g.fillText(canvas.dataset.title, 50, 13);
  const rows = live.rows;
  if (rows.length < 2) return;
  const t1 = rows[rows.length - 1][0], t0 = t1 - HISTORY_S;
  let lo = Infinity, hi = -Infinity;
  for (const r of rows) for (const c of cols) {
    const v = r[c]; if (v === null) continue; if (v < lo) lo = v; if (v > hi) hi = v;
  }
  if (!(hi > lo)) { hi = lo + 1; lo -= 1; }
  const pad = (hi - lo) * 0.08; lo -= pad; hi += pad;
  const L = 48, R = 6, T = 18, B = 16;
  const x = t => L + (t - t0) / HISTORY_S * (w - L - R);
  const y = v => T + (hi - v) / (hi - lo) * (h - T - B);
  g.strokeStyle = "#ddd"; g.lineWidth = 1; g.fillStyle = "#666"; g.font = "11px sans-serif";
  const step = niceStep((hi - lo) / 4);
  const digits = Math.max(0, -Math.floor(Math.log10(step)));
  for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) {
    const yy = y(v);
    g.beginPath(); g.moveTo(L, yy); g.lineTo(w - R, yy); g.stroke();
    g.fillText(v.toFixed(digits), 2, yy + 4);
  }
  for (let s = Math.ceil(t0 / 5) * 5; s <= t1; s += 5) {
    const xx = x(s); g.beginPath(); g.moveTo(xx, T); g.lineTo(xx, h - B); g.stroke();
    if (xx < w - 30) g.fillText(`${s.toFixed(0)} s`, xx - 12, h - 3);
  }
  if (lo < 0 && hi > 0) { g.strokeStyle = "#999"; g.beginPath(); g.moveTo(L, y(0)); g.lineTo(w - R, y(0)); g.stroke(); }
  cols.forEach((c, k) => {
    g.strokeStyle = COLORS[k % COLORS.length]; g.lineWidth = 1.3; g.beginPath();
    let pen = false;
    for (const r of rows) {
      if (r[0] < t0 || r[c] === null) { pen = false; continue; }
      if (pen) g.lineTo(x(r[0]), y(r[c])); else { g.moveTo(x(r[0]), y(r[c])); pen = true; }
    }
    g.stroke();
  });
}

function frame() {
  if (dirty) {
    dirty = false;
    // row fields: t_s, cmd_vel, act_vel, vel_err, following_error, cmd_trq, act_trq
    drawChart($("c_vel"), [1, 2]);
    drawChart($("c_verr"), [3]);
    drawChart($("c_ferr"), [4]);
    drawChart($("c_trq"), [5, 6]);
    live.drawn += 1;
  }
  requestAnimationFrame(frame);
}

async function post(path) {
  try {
    const r = await fetch(path, { method: "POST" });
    const doc = await r.json();
    $("note").textContent = doc.done || doc.error || "";
  } catch (e) {
    $("note").textContent = `${path}: ${e}`;
  }
}
$("stop").onclick = () => post("/stop");
$("keepbest").onclick = () => post("/keep-best");

function connect() {
  const es = new EventSource("/events");
  es.onmessage = onMessage;
  es.onerror = () => {
    live.reconnects += 1;
    const st = live.state;
    $("note").textContent = (st && String(st.state).startsWith("finished")) ?
      "the session has ended (the process closed the stream)" :
      "connection lost: retrying";
  };
}
window.addEventListener("resize", () => { dirty = true; });
connect();
requestAnimationFrame(frame);
