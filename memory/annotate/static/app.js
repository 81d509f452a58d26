// memory.annotate: the annotation page. Plain JavaScript, no build step.
// Every change is sent to the server at once, one request after another, and the page redraws from the state the
// server answers with (the server is the only place that decides what is saved).
"use strict";

const CELL = 92;          // px per frame in the filmstrip (matches --cell in app.css)
const ARC_H = 120;        // px of the arc band above the frames
const IDLE_MS = 60000;    // no input for this long: the time stops counting
const FLUSH_S = 5;        // report annotation time every this many seconds

const $ = (id) => document.getElementById(id);
const app = {
  info: null,             // /api/dataset
  i: null,                // current demonstration
  demo: null,             // its state, as the server last answered
  states: new Map(),      // index -> last state seen (its version is what a replacement is made against)
  cursor: 0,
  hover: null,
  pending: null,          // p of a half-made pair
  undo: new Map(),        // index -> stack of changes
  queue: Promise.resolve(),
  inflight: 0,
  timer: { demo: null, seconds: 0, lastInput: Date.now(), lastTick: performance.now() },
};

// ------------------------------------------------------------------------------------------------ server
// api(): api.js

function setSaveState(kind, text) {
  const el = $("save-state");
  el.className = "save-state " + kind;
  el.textContent = text;
}

function status(message, isError) {
  const el = $("status");
  el.textContent = message || "";
  el.className = isError ? "error" : "";
}

function accept(state) {
  app.states.set(state.index, state);
  app.info.annotated_flags = state.annotated_flags;
  app.info.annotated_count = state.annotated_count;
  app.info.count = state.count;
  if (state.index === app.i) {
    app.demo = state;
    render();
  } else {
    renderProgress();
  }
}

// Run one change after the previous one finished, so clicks are saved in the order they were made.
function change(index, run, undoEntry) {
  app.inflight += 1;
  setSaveState("saving", "saving…");
  app.queue = app.queue.then(async () => {
    try {
      const state = await run();
      if (undoEntry && state.changed !== false) {
        if (!app.undo.has(index)) app.undo.set(index, []);
        app.undo.get(index).push(undoEntry);
      }
      accept(state);
      status("");
      setSaveState("saved", "saved");
    } catch (err) {
      setSaveState("error", "not saved");
      status(err.message, true);
      if (err.status === 409 || err.status === 404) await reload(index);
    } finally {
      app.inflight -= 1;
    }
  });
  return app.queue;
}

async function reload(index) {
  try {
    accept(await api("GET", `/api/demo/${index}`));
  } catch (err) {
    status(err.message, true);
  }
}

function addPair(index, p, q, isUndo) {
  return change(index, () => api("POST", `/api/demo/${index}/pairs`, { p, q }), isUndo ? null : { op: "add", p, q });
}

function removePair(index, p, q, isUndo) {
  return change(index, () => api("DELETE", `/api/demo/${index}/pairs/${p}/${q}`), isUndo ? null : { op: "remove", p, q });
}

function putPairs(index, pairs, isUndo) {
  const current = app.states.get(index);
  const before = current.annotated ? current.pairs.map((x) => x.slice()) : null;
  return change(
    index,
    // the version is read when the request goes out, after the changes queued before it
    () => api("PUT", `/api/demo/${index}/pairs`, { pairs, base: app.states.get(index).version }),
    isUndo ? null : { op: "put", before },
  );
}

function undo() {
  const stack = app.undo.get(app.i) || [];
  const last = stack.pop();
  if (!last) {
    status("nothing to undo on this demonstration");
    return;
  }
  if (last.op === "add") removePair(app.i, last.p, last.q, true);
  else if (last.op === "remove") addPair(app.i, last.p, last.q, true);
  else putPairs(app.i, last.before, true);
  status(`undid ${last.op}${last.op === "put" ? "" : ` (${last.p}, ${last.q})`}`);
}

// ---------------------------------------------------------------------------------------------- drawing

function actionName(a) {
  const names = app.info.action_names;
  return a >= 0 && a < names.length ? names[a] : String(a);
}

function frameUrl(t, size) {
  return `/api/demo/${app.i}/frame/${t}?size=${size}`;
}

function buildStrip() {
  const T = app.demo.length;
  const frames = $("frames");
  frames.replaceChildren();
  for (let t = 0; t < T; t++) {
    const div = document.createElement("div");
    div.className = "frame";
    div.dataset.t = t;
    const img = document.createElement("img");
    img.loading = "lazy";
    img.alt = `frame ${t}`;
    img.src = frameUrl(t, "thumb");
    const label = document.createElement("div");
    label.className = "t";
    label.textContent = `t = ${t}`;
    const act = document.createElement("div");
    act.className = "action";
    act.textContent = actionName(app.demo.actions[t]);
    act.title = `a_${t} = ${app.demo.actions[t]} (${actionName(app.demo.actions[t])})`;
    div.append(img, label, act);
    frames.append(div);
  }
  const svg = $("arcs");
  svg.setAttribute("width", T * CELL);
  svg.setAttribute("height", ARC_H);
  svg.setAttribute("viewBox", `0 0 ${T * CELL} ${ARC_H}`);
  $("strip-inner").style.width = `${T * CELL}px`;
  app.builtFor = `${app.i}:${T}`;
}

function arcPath(p, q) {
  const x1 = p * CELL + CELL / 2, x2 = q * CELL + CELL / 2, base = ARC_H - 2;
  if (p === q) return `M ${x1 - 8} ${base} C ${x1 - 22} ${base - 40}, ${x1 + 22} ${base - 40}, ${x1 + 8} ${base}`;
  const h = Math.min(ARC_H - 8, 18 + 0.3 * (x2 - x1));
  return `M ${x1} ${base} Q ${(x1 + x2) / 2} ${base - 2 * h} ${x2} ${base}`;
}

function drawArcs() {
  const svg = $("arcs");
  svg.replaceChildren();
  const ns = "http://www.w3.org/2000/svg";
  for (const [p, q] of app.demo.pairs) {
    const path = document.createElementNS(ns, "path");
    path.setAttribute("d", arcPath(p, q));
    path.dataset.p = p;
    path.dataset.q = q;
    path.classList.add("arc");
    const title = document.createElementNS(ns, "title");
    title.textContent = `(${p}, ${q}): o_${p} recalled for a_${q}`;
    path.append(title);
    svg.append(path);
  }
  if (app.pending !== null && app.hover !== null && app.hover !== app.pending) {
    const path = document.createElementNS(ns, "path");
    path.setAttribute("d", arcPath(Math.min(app.pending, app.hover), Math.max(app.pending, app.hover)));
    path.classList.add("pending");
    svg.append(path);
  }
}

function drawPairs() {
  const list = $("pairs");
  list.replaceChildren();
  for (const [p, q] of app.demo.pairs) {
    const li = document.createElement("li");
    li.dataset.p = p;
    li.dataset.q = q;
    const text = document.createElement("span");
    text.className = "pair";
    text.textContent = `(${p}, ${q})`;
    text.title = `o_${p} is recalled to choose a_${q}`;
    const button = document.createElement("button");
    button.className = "remove";
    button.textContent = "remove";
    button.setAttribute("aria-label", `remove (${p}, ${q})`);
    button.addEventListener("click", () => removePair(app.i, p, q));
    li.addEventListener("mouseenter", () => highlightPair(p, q, true));
    li.addEventListener("mouseleave", () => highlightPair(p, q, false));
    li.append(text, button);
    list.append(li);
  }
  $("pair-count").textContent = `${app.demo.pairs.length}`;
  const flag = $("annotated-flag");
  flag.textContent = app.demo.annotated ? "annotated" : "not annotated";
  flag.className = "flag" + (app.demo.annotated ? " yes" : "");
  const inPair = new Set(app.demo.pairs.flat());
  for (const div of $("frames").children) div.classList.toggle("in-pair", inPair.has(Number(div.dataset.t)));
  $("undo").disabled = !(app.undo.get(app.i) || []).length;
  $("clear").disabled = !app.demo.annotated;
  $("no-pairs").disabled = app.demo.annotated && app.demo.pairs.length === 0;
}

function highlightPair(p, q, on) {
  for (const path of $("arcs").querySelectorAll("path.arc")) {
    if (Number(path.dataset.p) === p && Number(path.dataset.q) === q) path.classList.toggle("hot", on);
  }
}

function drawExpert() {
  const E = app.demo.expert;
  const canvas = $("expert");
  const ratio = window.devicePixelRatio || 1;
  const px = 300;
  canvas.width = px * ratio;
  canvas.height = px * ratio;
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  const n = E.size, cell = px / n;
  ctx.fillStyle = "#fff";
  ctx.fillRect(0, 0, px, px);
  // causal entries (key <= query) are the ones the memory loss runs over
  ctx.fillStyle = "#eef0f4";
  ctx.beginPath();
  ctx.moveTo(0, 0);
  ctx.lineTo(cell, 0);
  ctx.lineTo(px, px - cell);
  ctx.lineTo(px, px);
  ctx.lineTo(0, px);
  ctx.closePath();
  ctx.fill();
  const focus = app.hover !== null ? app.hover : app.cursor;
  ctx.fillStyle = "rgba(37, 99, 235, 0.16)";
  for (let k = 0; k < n; k++) {
    if (E.token_step[k] === focus) {
      ctx.fillRect(0, k * cell, px, cell);
      ctx.fillRect(k * cell, 0, cell, px);
    }
  }
  ctx.fillStyle = "#c92a2a";
  const m = Math.max(cell, 2);
  for (const [r, c] of E.ones) ctx.fillRect(c * cell, r * cell, m, m);
  $("expert-size").textContent = `${n} x ${n} tokens, ${E.ones.length} ones`;
}

function drawLarge() {
  const t = app.hover !== null ? app.hover : app.cursor;
  const img = $("large");
  const url = frameUrl(t, "large");
  if (img.getAttribute("src") !== url) img.src = url;
  const a = app.demo.actions[t];
  $("large-caption").textContent = `o_${t} of ${app.demo.length} · action a_${t} = ${actionName(a)}`;
  for (const div of $("frames").children) div.classList.toggle("cursor", Number(div.dataset.t) === app.cursor);
}

function drawPending() {
  const el = $("pending");
  for (const div of $("frames").children) div.classList.toggle("pending-p", Number(div.dataset.t) === app.pending);
  if (app.pending === null) {
    el.hidden = true;
  } else {
    el.hidden = false;
    el.textContent = `p = ${app.pending}: now click frame q (Esc to drop)`;
  }
}

function renderProgress() {
  const info = app.info;
  $("progress-text").textContent = `${info.annotated_count} / ${info.count} demonstrations annotated`;
  $("progress-bar").style.width = `${(100 * info.annotated_count) / Math.max(info.count, 1)}%`;
  $("demo-count").textContent = `of ${info.count}`;
  $("demo-index").max = info.count - 1;
}

function render() {
  if (!app.demo) return;
  if (app.builtFor !== `${app.i}:${app.demo.length}`) buildStrip();
  drawArcs();
  drawPairs();
  drawExpert();
  drawLarge();
  drawPending();
  renderProgress();
  const d = app.demo;
  $("demo-index").value = d.index;
  $("prev").disabled = d.index <= 0;
  $("next").disabled = d.index >= d.count - 1;
  $("demo-info").textContent =
    `${d.length} steps · env seed ${d.seed} · ${d.success ? "successful" : "failed"} · ` +
    `${Math.round(d.annotation_seconds + app.timer.seconds)} s spent annotating`;
}

// ------------------------------------------------------------------------------------------- navigation

async function go(index) {
  if (!app.info) return;
  index = Math.max(0, Math.min(app.info.count - 1, Number(index) || 0));
  flushTime(false);
  app.timer.demo = index;
  app.i = index;
  app.pending = null;
  app.cursor = 0;
  app.hover = null;
  if (location.hash !== `#demo=${index}`) history.replaceState(null, "", `#demo=${index}`);
  try {
    const state = await api("GET", `/api/demo/${index}`);
    if (app.i === index) accept(state);
    document.title = `memory.annotate · demonstration ${index}`;
  } catch (err) {
    status(err.message, true);
  }
}

function nextUnannotated() {
  const flags = app.info.annotated_flags, n = flags.length;
  for (let k = 1; k <= n; k++) {
    const j = (app.i + k) % n;
    if (!flags[j]) return go(j);
  }
  status("every demonstration is annotated");
}

function setCursor(t) {
  if (!app.demo) return;
  app.cursor = Math.max(0, Math.min(app.demo.length - 1, t));
  const div = $("frames").children[app.cursor];
  if (div) div.scrollIntoView({ block: "nearest", inline: "nearest" });
  drawLarge();
  drawExpert();
}

function clickFrame(t) {
  app.cursor = t;
  if (app.pending === null) {
    app.pending = t;
    drawPending();
    drawLarge();
    return;
  }
  let p = app.pending, q = t;
  app.pending = null;
  if (p > q) [p, q] = [q, p]; // clicked the later frame first: the pair is the same
  drawPending();
  addPair(app.i, p, q);
}

// ---------------------------------------------------------------------------------------------- timing

function flushTime(keepalive) {
  const s = Math.round(app.timer.seconds * 1000) / 1000;
  const index = app.timer.demo;
  if (s <= 0 || index === null) return;
  app.timer.seconds = 0;
  api("POST", `/api/demo/${index}/time`, { seconds: s }, { keepalive: !!keepalive })
    .then((r) => {
      const state = app.states.get(index);
      if (state) state.annotation_seconds = r.annotation_seconds;
    })
    .catch((err) => status(`annotation time not saved: ${err.message}`, true));
}

function tick() {
  const now = performance.now();
  const dt = (now - app.timer.lastTick) / 1000;
  app.timer.lastTick = now;
  const active = document.visibilityState === "visible" && Date.now() - app.timer.lastInput < IDLE_MS;
  if (app.demo && active) app.timer.seconds += Math.min(dt, 2);
  if (app.timer.seconds >= FLUSH_S) flushTime(false);
}

// -------------------------------------------------------------------------------------------- wiring

function wire() {
  const frames = $("frames");
  frames.addEventListener("click", (e) => {
    const div = e.target.closest(".frame");
    if (div) clickFrame(Number(div.dataset.t));
  });
  frames.addEventListener("mouseover", (e) => {
    const div = e.target.closest(".frame");
    if (!div) return;
    const t = Number(div.dataset.t);
    if (t !== app.hover) {
      app.hover = t;
      drawLarge();
      drawExpert();
      if (app.pending !== null) drawArcs();
    }
  });
  frames.addEventListener("mouseleave", () => {
    app.hover = null;
    drawLarge();
    drawExpert();
    drawArcs();
  });
  $("prev").addEventListener("click", () => go(app.i - 1));
  $("next").addEventListener("click", () => go(app.i + 1));
  $("next-unannotated").addEventListener("click", nextUnannotated);
  $("demo-index").addEventListener("change", (e) => go(e.target.value));
  $("undo").addEventListener("click", undo);
  $("no-pairs").addEventListener("click", () => putPairs(app.i, []));
  $("clear").addEventListener("click", () => putPairs(app.i, null));
  $("expert").addEventListener("mousemove", (e) => {
    const E = app.demo && app.demo.expert;
    if (!E) return;
    const box = e.target.getBoundingClientRect();
    const r = Math.floor(((e.clientY - box.top) / box.height) * E.size);
    const c = Math.floor(((e.clientX - box.left) / box.width) * E.size);
    if (r < 0 || c < 0 || r >= E.size || c >= E.size) return;
    const one = E.ones.some(([a, b]) => a === r && b === c);
    $("expert-hover").textContent =
      `E[${E.token_kind[r]}_${E.token_step[r]}, ${E.token_kind[c]}_${E.token_step[c]}] = ${one ? 1 : 0}`;
  });
  for (const ev of ["mousemove", "keydown", "mousedown", "wheel", "scroll", "touchstart"]) {
    window.addEventListener(ev, () => { app.timer.lastInput = Date.now(); }, { passive: true, capture: true });
  }
  document.addEventListener("keydown", onKey);
  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState === "hidden") flushTime(true);
    else if (app.i !== null) reload(app.i); // another tab may have changed it meanwhile
  });
  window.addEventListener("pagehide", () => flushTime(true));
  window.addEventListener("hashchange", () => {
    const m = location.hash.match(/demo=(\d+)/);
    if (m && Number(m[1]) !== app.i) go(Number(m[1]));
  });
  setInterval(tick, 1000);
}

function onKey(e) {
  if (e.target instanceof HTMLInputElement) return;
  if (!app.demo) return;
  const k = e.key;
  if ((e.ctrlKey || e.metaKey) && k.toLowerCase() === "z") {
    undo();
  } else if (e.ctrlKey || e.metaKey || e.altKey) {
    return;
  } else if (k === "ArrowRight") {
    setCursor(app.cursor + (e.shiftKey ? 10 : 1));
  } else if (k === "ArrowLeft") {
    setCursor(app.cursor - (e.shiftKey ? 10 : 1));
  } else if (k === "Home") {
    setCursor(0);
  } else if (k === "End") {
    setCursor(app.demo.length - 1);
  } else if (k === "Enter" || k === " ") {
    clickFrame(app.cursor);
  } else if (k === "Escape") {
    app.pending = null;
    drawPending();
    drawArcs();
  } else if (k === "]" || k === "j" || k === "PageDown") {
    go(app.i + 1);
  } else if (k === "[" || k === "k" || k === "PageUp") {
    go(app.i - 1);
  } else if (k === "n") {
    nextUnannotated();
  } else if (k === "z") {
    undo();
  } else {
    return;
  }
  e.preventDefault();
}

async function main() {
  wire();
  try {
    app.info = await api("GET", "/api/dataset");
  } catch (err) {
    status(`cannot load the dataset: ${err.message}`, true);
    return;
  }
  $("dataset-name").textContent = `${app.info.name} · ${app.info.task} · ${app.info.frame_kind} frames`;
  if (app.info.play) {
    $("play-link").title = `play mode is not available: ${app.info.play}`;
    $("play-link").classList.add("muted");
  }
  renderProgress();
  const m = location.hash.match(/demo=(\d+)/);
  await go(m ? Number(m[1]) : 0);
  setSaveState("saved", "saved");
}

main();
