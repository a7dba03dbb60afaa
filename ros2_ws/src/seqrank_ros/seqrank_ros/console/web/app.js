// SeqRank operator console: long-polls /api/query, animates both segments in lockstep,
// posts answers to /api/answer with the run's token, and refreshes the status once a second.
"use strict";

const TOKEN = document.querySelector('meta[name="seqrank-token"]').content;
const FRAME_MS = Number(document.body.dataset.frameMs) || 450;
const SVG_NS = "http://www.w3.org/2000/svg";
const HEADINGS = ["\u2192", "\u2197", "\u2191", "\u2196", "\u2190", "\u2199", "\u2193", "\u2198"];
const KEYS = { ArrowLeft: 1, "1": 1, ArrowRight: 2, "2": 2, e: 3, E: 3, "3": 3, s: 4, S: 4, "4": 4 };
const LABEL_NAMES = { 1: "left better", 2: "right better", 3: "equal", 4: "skip" };

let shown = null;        // the query on screen (JSON from /api/query)
let afterId = 0;         // long-poll for a query other than this one
let busy = false;        // an answer is in flight
let step = 0;
const sprites = { left: null, right: null };
// query_id -> Date.now() when the page showed it (read by tests and the benchmark).
window.seqrankShown = {};

const $ = (id) => document.getElementById(id);

function setMessage(text, error = false) {
  const el = $("message");
  el.textContent = text;
  el.classList.toggle("error", error);
}

function setButtons(enabled) {
  for (const b of document.querySelectorAll(".answers button")) b.disabled = !enabled;
}

function loadImage(url) {
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => reject(new Error("clip " + url + " did not load"));
    img.src = url;
  });
}

// -- top-down plot --------------------------------------------------------------------------
function bounds(query) {
  let xs = [], ys = [];
  for (const side of [query.left, query.right]) {
    if (!side.paths) continue;
    for (const key of ["block", "target", "tool"]) {
      for (const [x, y] of side.paths[key]) { xs.push(x); ys.push(y); }
    }
  }
  if (!xs.length) return null;
  const pad = 0.05;
  let x0 = Math.min(...xs) - pad, x1 = Math.max(...xs) + pad;
  let y0 = Math.min(...ys) - pad, y1 = Math.max(...ys) + pad;
  // Same scale on both axes (and both sides): 240 x 180 viewBox.
  const scale = Math.min(240 / (x1 - x0), 180 / (y1 - y0));
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  return (p) => [120 + (p[0] - cx) * scale, 90 - (p[1] - cy) * scale];
}

function svgEl(tag, attrs) {
  const el = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  return el;
}

function drawPlot(svg, side, toPx) {
  svg.replaceChildren();
  if (!side.paths || !toPx) return;
  const pts = (key) => side.paths[key].map((p) => toPx(p).map((v) => v.toFixed(1)).join(",")).join(" ");
  const [tx, ty] = toPx(side.paths.target[side.paths.target.length - 1]);
  svg.append(svgEl("circle", { class: "target", cx: tx, cy: ty, r: 8 }));
  svg.append(svgEl("polyline", { class: "tool-path", points: pts("tool") }));
  svg.append(svgEl("polyline", { class: "block-path", points: pts("block") }));
  const [sx, sy] = toPx(side.paths.block[0]);
  svg.append(svgEl("rect", { class: "start", x: sx - 4, y: sy - 4, width: 8, height: 8 }));
  svg.append(svgEl("rect", { class: "block-now", x: 0, y: 0, width: 8, height: 8 }));
  svg.append(svgEl("circle", { class: "tool-now", cx: 0, cy: 0, r: 3 }));
}

function moveMarkers(svg, side, toPx, i) {
  if (!side.paths || !toPx) return;
  const k = Math.min(i, side.paths.block.length - 1);
  const [bx, by] = toPx(side.paths.block[k]);
  const [ox, oy] = toPx(side.paths.tool[k]);
  const block = svg.querySelector(".block-now"), tool = svg.querySelector(".tool-now");
  if (block) { block.setAttribute("x", bx - 4); block.setAttribute("y", by - 4); }
  if (tool) { tool.setAttribute("cx", ox); tool.setAttribute("cy", oy); }
}

// -- animation ------------------------------------------------------------------------------
function frameCount(side) {
  return side.paths ? side.paths.block.length : side.length;
}

function drawFrame(name, side, i) {
  const sprite = sprites[name];
  const canvas = document.querySelector(`#side-${name} .clip`);
  if (!sprite || !canvas || !side.clip) return;
  const c = side.clip;
  if (canvas.width !== c.width || canvas.height !== c.height) { canvas.width = c.width; canvas.height = c.height; }
  const k = Math.min(i, c.frames - 1);
  canvas.getContext("2d").drawImage(sprite, (k % c.columns) * c.pitch_w, Math.floor(k / c.columns) * c.pitch_h,
                                    c.width, c.height, 0, 0, c.width, c.height);
}

let toPx = null;
function tick() {
  if (!shown) return;
  const n = Math.max(frameCount(shown.left), frameCount(shown.right));
  // Hold the last frame (the outcome) twice as long before looping.
  const i = step % (n + 1);
  for (const name of ["left", "right"]) {
    const side = shown[name];
    drawFrame(name, side, i);
    moveMarkers(document.querySelector(`#side-${name} .plot`), side, toPx, i);
  }
  const k = Math.min(i, n - 1);
  const actions = (name) => (k < shown[name].length ? HEADINGS[shown[name].actions[k]] : "end");
  $("step-label").textContent = `step ${Math.min(k + 1, n)} / ${n}   next push: left ${actions("left")}   right ${actions("right")}`;
  step += 1;
}
setInterval(tick, FRAME_MS);

// -- the ranked strip (insertion) ----------------------------------------------------------
// One cell per rank (tied segments share one), best first. Ranks inside the challenger's open
// bracket are shaded, the defender's rank is outlined, and a bar marks each end of the
// bracket; a long list keeps its ends, the bracket's edges and the defender, with gaps.
function positionText(r) {
  const n = r.classes.length, lo = r.lo, hi = r.hi;
  if (!n) return "the list starts with this answer";
  const where = lo === 0 && hi === n ? "anywhere in the list" : lo === 0 ? `above rank ${hi + 1}`
    : hi === n ? `below rank ${lo}` : `below rank ${lo}, above rank ${hi + 1}`;
  return `${where}: ${hi - lo + 1} of ${n + 1} places left`;
}

function drawRanking(query) {
  const box = $("ranking");
  const r = query.ranking;
  box.hidden = !r;
  if (!r) return;
  const strip = $("ranking-strip");
  strip.replaceChildren();
  const n = r.classes.length, mid = r.defender_rank;
  const keep = new Set();
  const add = (a, b) => { for (let k = Math.max(0, a); k < Math.min(n, b); k++) keep.add(k); };
  if (n <= 24) add(0, n); else { add(0, 2); add(n - 2, n); add(r.lo - 1, r.lo + 2); add(mid - 1, mid + 2); add(r.hi - 2, r.hi + 1); }
  const cell = (cls, text) => { const li = document.createElement("li"); li.className = cls; li.textContent = text; strip.append(li); return li; };
  let last = -1;
  for (let k = 0; k <= n; k++) {
    if (k === r.lo) cell("slot", "|").dataset.edge = "lo";
    if (k === r.hi) cell("slot", "|").dataset.edge = "hi";
    if (k === n || !keep.has(k)) continue;
    if (last >= 0 && k > last + 1) cell("gap", "\u2026");
    const li = cell("rank", String(k + 1));
    li.classList.toggle("open", k >= r.lo && k < r.hi);
    li.classList.toggle("defender", k === mid);
    li.dataset.rank = String(k);
    li.dataset.segments = r.classes[k].join(" ");
    li.title = `rank ${k + 1}: segment${r.classes[k].length > 1 ? "s" : ""} ${r.classes[k].join(", ")}`;
    last = k;
  }
  $("ranking-caption").textContent = `challenger (segment ${r.challenger}) ${positionText(r)}`;
}

// -- queries --------------------------------------------------------------------------------
function caption(side) {
  const pushes = side.actions.map((a) => HEADINGS[a]).join("");
  const dist = side.distance ? `block to target ${(side.distance[0] * 100).toFixed(1)} \u2192 ${(side.distance[1] * 100).toFixed(1)} cm; ` : "";
  return `${dist}episode ${side.episode}, steps ${side.start_step}-${side.start_step + side.length - 1}; pushes ${pushes}`;
}

async function show(query) {
  const rendered = Boolean(query.left.clip && query.right.clip);
  if (rendered) {
    try {
      [sprites.left, sprites.right] = await Promise.all([loadImage(query.left.clip.url), loadImage(query.right.clip.url)]);
    } catch (err) {
      sprites.left = sprites.right = null;
      setMessage(err.message + "; showing the plot only", true);
    }
  } else {
    sprites.left = sprites.right = null;
  }
  document.body.classList.toggle("mode-plot", !sprites.left);
  toPx = bounds(query);
  for (const name of ["left", "right"]) {
    const article = $(`side-${name}`);
    const side = query[name];
    const defender = query.defender === name;
    article.classList.toggle("defender", defender);
    article.dataset.segmentId = side.segment_id;
    const badge = article.querySelector(".badge");
    badge.hidden = !defender;
    badge.textContent = query.method === "root" ? "defender: current best"
      : query.ranking && query.ranking.classes.length ? `defender: rank ${query.ranking.defender_rank + 1}` : "defender";
    drawPlot(article.querySelector(".plot"), side, toPx);
    article.querySelector(".caption").textContent = caption(side);
  }
  shown = query;
  afterId = query.query_id;
  step = 0;
  tick();
  drawRanking(query);
  const note = $("confirm-note");
  note.hidden = !query.confirms;
  note.textContent = query.confirms ? `Asked again: the pair of query ${query.confirms}, sides swapped. ` +
    "That answer enters the ranking only if this one agrees." : "";
  document.body.dataset.confirms = String(query.confirms || 0);
  $("query-label").textContent = `query ${query.query_id}`;
  $("method").textContent = `${query.method} comparison, session ${query.session}`;
  document.body.dataset.queryId = String(query.query_id);
  window.seqrankShown[query.query_id] = Date.now();
  setButtons(Boolean(TOKEN));
  setMessage(TOKEN ? "Which is better?" : "read-only: no token", !TOKEN);
}

function showWaiting(message) {
  shown = null;
  setButtons(false);
  document.body.dataset.queryId = "0";
  $("query-label").textContent = "no query";
  setMessage(message || "waiting for a query");
}

async function pollQueries() {
  for (;;) {
    try {
      const res = await fetch(`/api/query?after=${afterId}&wait=20`, { cache: "no-store" });
      const query = await res.json();
      if (!res.ok) throw new Error(query.error || res.statusText);
      if (query.available) {
        if (!shown || query.query_id !== shown.query_id) await show(query);
      } else if (!busy) {
        showWaiting(query.message);
      }
    } catch (err) {
      setMessage("console unreachable: " + err.message, true);
      await new Promise((r) => setTimeout(r, 1000));
    }
  }
}

async function answer(label) {
  if (!shown || busy || !TOKEN) return;
  busy = true;
  const query = shown;
  const button = document.querySelector(`.answers button[data-label="${label}"]`);
  button.classList.add("pressed");
  setButtons(false);
  try {
    const res = await fetch("/api/answer", {
      method: "POST",
      headers: { "Content-Type": "application/json", "X-Seqrank-Token": TOKEN },
      body: JSON.stringify({ query_id: query.query_id, label: label }),
    });
    const body = await res.json();
    if (res.ok && body.accepted) {
      afterId = query.query_id;
      if (shown === query) showWaiting(`${LABEL_NAMES[label]}: ${body.feedback_count} answers, ${body.pair_count} pairs; loading the next query`);
    } else {
      setMessage(`answer refused (${res.status}): ${body.message || body.error}`, true);
      if (shown === query) setButtons(res.status !== 403);
    }
  } catch (err) {
    setMessage("answer not sent: " + err.message, true);
    if (shown === query) setButtons(true);
  } finally {
    button.classList.remove("pressed");
    busy = false;
  }
}

for (const b of document.querySelectorAll(".answers button")) {
  b.addEventListener("click", () => answer(Number(b.dataset.label)));
}
document.addEventListener("keydown", (ev) => {
  if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
  const label = KEYS[ev.key];
  if (label) { ev.preventDefault(); answer(label); }
});

// -- status ---------------------------------------------------------------------------------
const fmt = (v, digits = 3) => (v === null || v === undefined ? "-" : Number(v).toFixed(digits));

function drawCounts(s) {
  const svg = $("counts");
  svg.replaceChildren();
  const strict = Math.max(0, s.feedback_count - s.equal_count - s.skip_count);
  const rows = [["preferred", strict], ["equal", s.equal_count], ["skip", s.skip_count], ["conflicts", s.conflict_count]];
  const top = Math.max(1, ...rows.map((r) => r[1]));
  rows.forEach(([name, n], i) => {
    const y = 4 + i * 21;
    svg.append(svgEl("rect", { x: 62, y: y, width: Math.max(1, (n / top) * 120), height: 15 }));
    const label = svgEl("text", { x: 0, y: y + 12 }); label.textContent = name; svg.append(label);
    const value = svgEl("text", { x: 186, y: y + 12 }); value.textContent = String(n); svg.append(value);
  });
}

function drawSpark(history) {
  const svg = $("spark");
  svg.replaceChildren();
  if (!history || history.length < 2) return;
  const maxF = Math.max(1, ...history.map((h) => h[1])), maxP = Math.max(1, ...history.map((h) => h[2]));
  const pts = history.map(([, f, p]) => `${(4 + (f / maxF) * 200).toFixed(1)},${(54 - (p / maxP) * 48).toFixed(1)}`);
  svg.append(svgEl("polyline", { points: pts.join(" ") }));
  const t = svgEl("text", { x: 4, y: 10 }); t.textContent = `${maxP} pairs / ${maxF} answers`; svg.append(t);
}

async function pollStatus() {
  try {
    const res = await fetch("/api/status", { cache: "no-store" });
    const st = await res.json();
    const s = st.node || {};
    $("st-clips").textContent = st.mode === "render" ? `rendered (${st.clips.cached} cached)` : "top-down plot";
    if (s.feedback_count !== undefined) {
      $("st-answers").textContent = s.feedback_count;
      $("st-pairs").textContent = s.pair_count;
      $("st-efficiency").textContent = fmt(s.efficiency, 2);
      $("st-model").textContent = s.reward_model_version ? `v${s.reward_model_version}` : "not trained yet";
      $("st-accuracy").textContent = `${fmt(s.reward_train_accuracy)} / ${fmt(s.reward_heldout_accuracy)}`;
      $("st-session").textContent = `${s.session} (${s.session_feedback} of ${s.answers_per_session} answers)`;
      $("st-tree").textContent = s.method === "root" ? `${s.tree_size} segments, root ${s.root_segment_id}` : `${s.tree_size} segments`;
      $("st-conflicts").textContent = s.conflict_count;
      drawCounts(s);
      drawSpark(s.history);
    }
  } catch (err) {
    $("st-clips").textContent = "status unavailable";
  }
}

$("token-banner").hidden = Boolean(TOKEN);
setInterval(pollStatus, 1000);
pollStatus();
pollQueries();
