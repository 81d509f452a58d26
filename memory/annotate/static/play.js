// memory.annotate play mode: drive the dataset's task with the keyboard and save the episode as a demonstration.
"use strict";

const $ = (id) => document.getElementById(id);
// Minigrid's own manual-control keys (minigrid/manual_control.py), for the LTMB tasks.
const MINIGRID_KEYS = {
  ArrowLeft: "left", ArrowRight: "right", ArrowUp: "forward", " ": "toggle",
  PageUp: "pickup", PageDown: "drop", Enter: "done",
};
const KEY_LABELS = { ArrowLeft: "←", ArrowRight: "→", ArrowUp: "↑", " ": "Space", PageUp: "PgUp", PageDown: "PgDn", Enter: "Enter" };
const play = { info: null, session: null, state: null, queue: Promise.resolve(), keymap: {} };

function status(message, isError) {
  const el = $("status");
  el.textContent = message || "";
  el.className = isError ? "error" : "";
}

function show(state) {
  play.state = state;
  play.session = state.session;
  $("play-view").src = state.frame;
  $("play-state").textContent = `step ${state.t} · env seed ${state.seed} · ${state.seconds.toFixed(1)} s`;
  const result = $("play-result");
  if (state.done) {
    result.hidden = false;
    result.textContent = state.success
      ? `Episode over: success in ${state.t} steps, ${state.seconds.toFixed(1)} s.`
      : `Episode over: failed after ${state.t} steps (not saved; press r for a new one).`;
  } else {
    result.hidden = true;
  }
  $("save").disabled = !(state.done && state.success) || state.saved_as !== null;
  if (state.saved_as !== null) {
    result.replaceChildren(`Saved as demonstration ${state.saved_as}: `);
    const a = document.createElement("a");
    a.href = `/#demo=${state.saved_as}`;
    a.textContent = "annotate it";
    a.id = "annotate-saved";
    result.append(a);
  }
}

function start() {
  play.queue = play.queue.then(async () => {
    status("");
    try {
      show(await api("POST", "/api/play", {}));
    } catch (err) {
      status(err.message, true);
    }
  });
  return play.queue;
}

// Keys are sent one after another in the order they were pressed, however fast they come.
function step(action) {
  play.queue = play.queue.then(async () => {
    if (!play.session || (play.state && play.state.done)) return;
    try {
      show(await api("POST", `/api/play/${play.session}/step`, { action }));
    } catch (err) {
      status(err.message, true);
    }
  });
  return play.queue;
}

function save() {
  play.queue = play.queue.then(async () => {
    try {
      const state = await api("POST", `/api/play/${play.session}/save`, {});
      show(state);
      status(`saved: the dataset now has ${state.count} demonstrations`);
    } catch (err) {
      status(err.message, true);
    }
  });
  return play.queue;
}

function buildKeys(names) {
  const table = $("keys");
  table.replaceChildren();
  const minigrid = play.info.frame_kind === "minigrid";
  for (let a = 0; a < names.length; a++) {
    const keys = [];
    if (minigrid) {
      for (const [k, name] of Object.entries(MINIGRID_KEYS)) if (name === names[a]) { play.keymap[k] = a; keys.push(KEY_LABELS[k]); }
    }
    if (a < 10) keys.push(String(a));
    const tr = document.createElement("tr");
    const tdKeys = document.createElement("td");
    for (const k of keys) {
      const kbd = document.createElement("kbd");
      kbd.textContent = k;
      tdKeys.append(kbd, " ");
    }
    const tdName = document.createElement("td");
    const button = document.createElement("button");
    button.textContent = names[a];
    button.dataset.action = a;
    button.addEventListener("click", () => step(a));
    tdName.append(button);
    tr.append(tdKeys, tdName);
    table.append(tr);
  }
}

document.addEventListener("keydown", (e) => {
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  let action = play.keymap[e.key];
  if (action === undefined && /^[0-9]$/.test(e.key) && Number(e.key) < play.info.action_names.length) action = Number(e.key);
  if (action !== undefined) step(action);
  else if (e.key === "r") start();
  else if (e.key === "s") save();
  else return;
  e.preventDefault();
});

async function main() {
  try {
    play.info = await api("GET", "/api/dataset");
  } catch (err) {
    status(`cannot load the dataset: ${err.message}`, true);
    return;
  }
  $("dataset-name").textContent = `${play.info.name} · ${play.info.task}`;
  if (play.info.play) {
    status(`play mode is not available: ${play.info.play}`, true);
    $("restart").disabled = true;
    return;
  }
  buildKeys(play.info.action_names);
  $("save").addEventListener("click", save);
  $("restart").addEventListener("click", start);
  await start();
}

main();
