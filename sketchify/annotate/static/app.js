// sketchify annotate: draw goal sketches over (line mode) or beside (free-hand mode) an image.
// Strokes are kept in image pixels, so the drawing is the same at any window size; the canvas
// holds the image's own resolution and is scaled by CSS. Drafts go to the server as you draw.
"use strict";

const COLOURS = ["#000000", "#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4"];
const IDLE_MS = 60000; // time with no input for this long is not counted as drawing time

const $ = (id) => document.getElementById(id);
const canvas = $("sketch");
const ctx = canvas.getContext("2d");
const photo = $("photo");

const state = {
  items: [], index: 0, config: { annotator: "", mode: "line" },
  strokes: [], undo: [], redo: [], seconds: 0,
  tool: "pen", colour: COLOURS[0], current: null, pointerId: null,
  lastInput: 0, savedOpacity: 60, draftTimer: null, draftDirty: false,
};

// ------------------------------------------------------------------------------- drawing

function pressureScale(stroke, p) {
  // a mouse reports 0.5 while a button is down; only a pen's pressure changes the width
  return stroke.pressure ? Math.min(1.8, Math.max(0.2, 0.2 + 1.6 * p)) : 1;
}

function drawSegment(stroke, a, b) {
  ctx.globalCompositeOperation = stroke.tool === "eraser" ? "destination-out" : "source-over";
  ctx.strokeStyle = stroke.color;
  ctx.fillStyle = stroke.color;
  ctx.lineCap = "round";
  ctx.lineJoin = "round";
  if (a === b) {
    ctx.beginPath();
    ctx.arc(a[0], a[1], (stroke.width * pressureScale(stroke, a[2])) / 2, 0, 2 * Math.PI);
    ctx.fill();
    return;
  }
  ctx.lineWidth = (stroke.width * (pressureScale(stroke, a[2]) + pressureScale(stroke, b[2]))) / 2;
  ctx.beginPath();
  ctx.moveTo(a[0], a[1]);
  ctx.lineTo(b[0], b[1]);
  ctx.stroke();
}

function drawStroke(stroke) {
  const pts = stroke.points;
  drawSegment(stroke, pts[0], pts[0]);
  for (let i = 1; i < pts.length; i++) drawSegment(stroke, pts[i - 1], pts[i]);
}

function redraw() {
  ctx.globalCompositeOperation = "source-over";
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  for (const s of state.strokes) drawStroke(s);
  if (state.current) drawStroke(state.current);
  ctx.globalCompositeOperation = "source-over";
}

function toImage(e) {
  // client pixels -> image pixels, whatever size the canvas is shown at
  const r = canvas.getBoundingClientRect();
  const x = ((e.clientX - r.left) / r.width) * canvas.width;
  const y = ((e.clientY - r.top) / r.height) * canvas.height;
  const p = e.pressure > 0 ? e.pressure : 0.5;
  return [Math.round(x * 100) / 100, Math.round(y * 100) / 100, Math.round(p * 1000) / 1000];
}

function onPointerDown(e) {
  if (state.current || !state.items.length) return;
  if (e.pointerType === "mouse" && e.button !== 0) return;
  e.preventDefault();
  canvas.setPointerCapture(e.pointerId);
  const eraser = state.tool === "eraser" || e.button === 5 || (e.buttons & 32) !== 0;
  state.pointerId = e.pointerId;
  state.current = {
    tool: eraser ? "eraser" : "pen", color: state.colour, width: Number($("width").value),
    pressure: e.pointerType === "pen", points: [toImage(e)],
  };
  drawSegment(state.current, state.current.points[0], state.current.points[0]);
  touch();
}

function onPointerMove(e) {
  if (!state.current || e.pointerId !== state.pointerId) return;
  e.preventDefault();
  const events = e.getCoalescedEvents ? e.getCoalescedEvents() : [];
  for (const ev of events.length ? events : [e]) {
    const pts = state.current.points;
    const p = toImage(ev);
    const last = pts[pts.length - 1];
    if (p[0] === last[0] && p[1] === last[1]) continue;
    pts.push(p);
    drawSegment(state.current, last, p);
  }
  touch();
}

function onPointerUp(e) {
  if (!state.current || e.pointerId !== state.pointerId) return;
  const stroke = state.current;
  state.current = null;
  state.pointerId = null;
  change(() => state.strokes.push(stroke));
}

// ------------------------------------------------------------------------------- history

function change(edit) {
  state.undo.push(state.strokes.slice());
  state.redo = [];
  edit();
  redraw();
  scheduleDraft();
  updateButtons();
}

// Undo and redo are one move between the two stacks: the current strokes go on one, the
// strokes popped from the other become current.
function travel(from, to) {
  if (!from.length) return;
  to.push(state.strokes);
  state.strokes = from.pop();
  redraw();
  scheduleDraft();
  updateButtons();
}

function undo() { travel(state.undo, state.redo); }

function redo() { travel(state.redo, state.undo); }

function clearAll() {
  if (state.strokes.length) change(() => { state.strokes = []; });
}

// ------------------------------------------------------------------------------- server

async function api(path, options) {
  const r = await fetch(path, options);
  const body = await r.json().catch(() => ({}));
  if (!r.ok) throw new Error(body.error || `${r.status} ${r.statusText}`);
  return body;
}

function status(text, error) {
  const el = $("status");
  el.textContent = text;
  el.classList.toggle("error", !!error);
}

function scheduleDraft() {
  state.draftDirty = true;
  clearTimeout(state.draftTimer);
  state.draftTimer = setTimeout(flushDraft, 300);
}

async function flushDraft(keepalive) {
  clearTimeout(state.draftTimer);
  if (!state.draftDirty || !state.items.length) return;
  state.draftDirty = false;
  const name = state.items[state.index].name;
  const draft = { version: 1, strokes: state.strokes, seconds: Math.round(state.seconds * 10) / 10 };
  try {
    await api(`/api/draft/${name}`, {
      method: "PUT", headers: { "Content-Type": "application/json" },
      body: JSON.stringify(draft), keepalive: !!keepalive,
    });
    const n = draft.strokes.length;
    status(`draft saved (${n} stroke${n === 1 ? "" : "s"})`);
  } catch (err) {
    state.draftDirty = true;
    status(`draft not saved: ${err.message}`, true);
  }
}

function sketchBlob() {
  // the strokes on white, at the image's size
  const out = document.createElement("canvas");
  out.width = canvas.width;
  out.height = canvas.height;
  const o = out.getContext("2d");
  o.fillStyle = "#ffffff";
  o.fillRect(0, 0, out.width, out.height);
  o.drawImage(canvas, 0, 0);
  return new Promise((resolve) => out.toBlob(resolve, "image/png"));
}

async function save(asNew) {
  if (!state.items.length) return;
  const item = state.items[state.index];
  if (!state.strokes.length) {
    status("nothing drawn yet: not saved", true);
    return;
  }
  let url = `/api/sketch/${item.name}?strokes=${state.strokes.length}&seconds=${state.seconds.toFixed(1)}`;
  if (item.sketch && !asNew) {
    const ok = window.confirm(`Replace ${item.sketch}, which you saved before?\n` +
                              "(Cancel saves nothing; Shift+S saves a new repeat instead.)");
    if (!ok) return;
    url += `&replace=${encodeURIComponent(item.sketch)}`;
  }
  status("saving…");
  try {
    const body = await sketchBlob();
    const res = await api(url, { method: "POST", headers: { "Content-Type": "image/png" }, body });
    item.sketch = res.saved;
    item.done = true;
    await flushDraft();
    status(`saved ${res.saved}`);
    updateProgress();
  } catch (err) {
    status(`not saved: ${err.message}`, true);
  }
}

// ------------------------------------------------------------------------------- items

function fit() {
  // the largest size that shows the whole image (two of them side by side in free-hand mode)
  if (!state.items.length) return;
  const item = state.items[state.index];
  const stage = $("stage");
  const free = state.config.mode === "freehand";
  const w = (stage.clientWidth - 16 - (free ? 12 : 0)) / (free ? 2 : 1);
  const h = stage.clientHeight - 16;
  const scale = Math.max(0.05, Math.min(w / item.width, h / item.height));
  for (const el of [$("board"), $("reference")]) {
    el.style.width = `${Math.floor(item.width * scale)}px`;
    el.style.height = `${Math.floor(item.height * scale)}px`;
  }
}

async function show(index) {
  await flushDraft();
  state.index = (index + state.items.length) % state.items.length;
  const item = state.items[state.index];
  canvas.width = item.width;
  canvas.height = item.height;
  photo.src = item.image;
  $("item-name").textContent = item.name;
  history.replaceState(null, "", `#${item.name}`);
  state.strokes = [];
  state.undo = [];
  state.redo = [];
  state.seconds = 0;
  fit();
  redraw();
  updateButtons();
  updateProgress();
  try {
    const draft = await api(`/api/draft/${item.name}`);
    if (state.items[state.index] !== item) return;
    state.strokes = draft.strokes || [];
    state.seconds = draft.seconds || 0;
    redraw();
    updateButtons();
    status(item.sketch ? `saved before as ${item.sketch}` : "");
  } catch (err) {
    status(`draft not loaded: ${err.message}`, true);
  }
}

function updateProgress() {
  const done = state.items.filter((it) => it.done).length;
  $("progress").textContent = `${done} of ${state.items.length} done`;
  $("progress").title = `image ${state.index + 1} of ${state.items.length}`;
}

function updateButtons() {
  $("undo").disabled = !state.undo.length;
  $("redo").disabled = !state.redo.length;
  $("clear").disabled = !state.strokes.length;
}

// ------------------------------------------------------------------------------- tools

function setTool(tool) {
  state.tool = tool;
  $("pen").classList.toggle("active", tool === "pen");
  $("eraser").classList.toggle("active", tool === "eraser");
}

function setColour(colour) {
  state.colour = colour;
  setTool("pen");
  for (const b of document.querySelectorAll(".swatch")) {
    b.classList.toggle("active", b.dataset.colour === colour);
  }
}

function setOpacity(value) {
  $("opacity").value = value;
  photo.style.opacity = String(Number($("opacity").value) / 100);
}

function touch() {
  state.lastInput = performance.now();
}

function tick() {
  // one second of drawing time, when the page is shown and someone used it recently
  if (document.visibilityState === "visible" && performance.now() - state.lastInput < IDLE_MS) {
    state.seconds += 1;
  }
}

function onKey(e) {
  const mod = e.ctrlKey || e.metaKey;
  const k = e.key;
  if (e.target instanceof HTMLInputElement && k.startsWith("Arrow")) return;
  const actions = {
    ArrowLeft: () => show(state.index - 1), ArrowRight: () => show(state.index + 1),
    p: () => setTool("pen"), e: () => setTool("eraser"),
    "[": () => bumpWidth(-1), "]": () => bumpWidth(1),
    Delete: clearAll, Backspace: clearAll,
    o: () => {
      if (Number($("opacity").value) > 0) { state.savedOpacity = $("opacity").value; setOpacity(0); }
      else setOpacity(state.savedOpacity || 60);
    },
    s: () => save(false), S: () => save(true),
  };
  let act = null;
  if (mod && (k === "z" || k === "Z")) act = e.shiftKey ? redo : undo;
  else if (mod && k === "y") act = redo;
  else if (mod && k === "s") act = () => save(false);
  else if (!mod && !e.altKey && /^[1-6]$/.test(k)) act = () => setColour(COLOURS[Number(k) - 1]);
  else if (!mod && !e.altKey) act = Object.hasOwn(actions, k) ? actions[k] : null;
  if (!act) return;
  e.preventDefault();
  touch();
  act();
}

function bumpWidth(step) {
  const w = $("width");
  w.value = String(Number(w.value) + step);
}

// ------------------------------------------------------------------------------- start

async function start() {
  for (const [i, c] of COLOURS.entries()) {
    const b = document.createElement("button");
    b.type = "button";
    b.className = "swatch";
    b.dataset.colour = c;
    b.style.background = c;
    b.title = `colour ${i + 1}`;
    b.addEventListener("click", () => setColour(c));
    $("colours").appendChild(b);
  }
  setColour(COLOURS[0]);
  canvas.addEventListener("pointerdown", onPointerDown);
  canvas.addEventListener("pointermove", onPointerMove);
  canvas.addEventListener("pointerup", onPointerUp);
  canvas.addEventListener("pointercancel", onPointerUp);
  $("prev").addEventListener("click", () => show(state.index - 1));
  $("next").addEventListener("click", () => show(state.index + 1));
  $("undo").addEventListener("click", undo);
  $("redo").addEventListener("click", redo);
  $("clear").addEventListener("click", clearAll);
  $("save").addEventListener("click", () => save(false));
  $("save-new").addEventListener("click", () => save(true));
  $("pen").addEventListener("click", () => setTool("pen"));
  $("eraser").addEventListener("click", () => setTool("eraser"));
  $("opacity").addEventListener("input", () => setOpacity($("opacity").value));
  document.addEventListener("keydown", onKey);
  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState === "hidden") flushDraft(true);
  });
  window.addEventListener("pagehide", () => flushDraft(true));
  window.addEventListener("resize", fit);
  setInterval(tick, 1000);

  state.config = await api("/api/config");
  const free = state.config.mode === "freehand";
  $("stage").className = free ? "freehand" : "line";
  if (free) $("reference").appendChild(photo); // the image beside a blank canvas
  $("who").textContent = `${state.config.annotator} · ${state.config.mode} mode`;
  setOpacity(free ? 100 : $("opacity").value);
  state.items = await api("/api/items");
  if (!state.items.length) {
    status("no images to sketch", true);
    return;
  }
  const wanted = state.items.findIndex((it) => `#${it.name}` === location.hash);
  const firstOpen = state.items.findIndex((it) => !it.done);
  await show(wanted >= 0 ? wanted : Math.max(0, firstOpen));
  document.body.dataset.ready = "1";
}

start().catch((err) => status(`cannot start: ${err.message}`, true));
