// The viewer page: pick a scene and models, post to /predict, draw one panel per model.
// Every URL is relative to the page, so the viewer works under any prefix the service is mounted at.

import { DT, HORIZON_STEPS, parseServerTiming, sceneMetrics, sceneView, splitRequest } from "./scene.js";
import { bounds, fitViewport, renderPanel, toWorld } from "./draw.js";

const $ = (id) => document.getElementById(id);
const state = {
  doc: null, // the scene file as loaded
  index: 0, // scene of the file
  view: null,
  imageBase: null, // URL folder that relative background images resolve against
  models: [],
  results: [], // [{model, info, prediction, timing, serverTiming, roundTripMs, error}]
  viewport: null,
  box: null,
  panels: [], // [{svg, result}] currently shown
};

function setStatus(text, error = false) {
  $("status").textContent = text;
  $("status").classList.toggle("error", error);
}

async function getJson(url) {
  const response = await fetch(url, { headers: { Accept: "application/json" } });
  if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
  return response.json();
}

function imageUrl() {
  const bg = state.view && state.view.background;
  if (!bg || !bg.image) return null;
  if (/^(data:|https?:|\/)/.test(bg.image)) return bg.image;
  return state.imageBase ? state.imageBase + encodeURIComponent(bg.image) : null;
}

// ----------------------------------------------------------------------------------------- scenes

function loadDoc(doc, imageBase) {
  splitRequest(doc); // throws with a message on a malformed file
  state.doc = doc;
  state.imageBase = imageBase;
  const scenes = "scenes" in doc ? doc.scenes : [doc];
  const pick = $("scene-index");
  pick.replaceChildren(...scenes.map((s, i) => new Option(s.id ? `${i}: ${s.id}` : `scene ${i}`, String(i))));
  $("scene-pick").hidden = scenes.length < 2;
  $("scene-json").value = JSON.stringify(doc, null, 1);
  selectScene(0);
  document.body.dataset.loads = String(Number(document.body.dataset.loads || 0) + 1); // for scripted use
}

function selectScene(index) {
  state.index = index;
  state.view = sceneView(state.doc, index);
  state.results = [];
  const v = state.view;
  const gt = v.hasGroundTruth ? "with ground truth" : "no ground truth";
  $("scene-info").textContent = `${v.roadType}, ${v.agents.length} agents, ${gt}, t0 = ${v.t0} s`;
  renderModels();
  refit();
  render();
  setStatus("");
}

async function loadExample(name) {
  const doc = await getJson(`examples/${encodeURIComponent(name)}`);
  loadDoc(doc, "examples/files/");
  setStatus(`loaded example ${name}`);
}

// ----------------------------------------------------------------------------------------- models

function renderModels() {
  const box = $("models");
  const road = state.view ? state.view.roadType : null;
  const fitting = new Set(state.models.filter((m) => road === null || m.road === road).map((m) => m.id));
  // keep the ticks that still fit the scene's road; with none left, tick the road's default model
  const ticked = new Set([...box.querySelectorAll("input:checked")].map((i) => i.value).filter((id) => fitting.has(id)));
  box.replaceChildren();
  for (const m of state.models) {
    const fits = fitting.has(m.id);
    const label = document.createElement("label");
    label.className = fits ? "" : "off";
    const input = Object.assign(document.createElement("input"), { type: "checkbox", value: m.id, disabled: !fits });
    input.checked = fits && (ticked.has(m.id) || (ticked.size === 0 && m.default));
    input.addEventListener("change", updatePredictButton);
    const ade = m.metrics && (m.metrics.ade ?? m.metrics.ADE);
    const facts = `${m.backend}, ${m.components} comp.${ade != null ? `, ADE ${Number(ade).toFixed(2)} m` : ""}`;
    const span = document.createElement("span");
    span.innerHTML = `<code></code> <span class="facts"></span>`;
    span.querySelector("code").textContent = m.id;
    span.querySelector(".facts").textContent = facts;
    label.append(input, span);
    box.appendChild(label);
  }
  if (state.models.length === 0) box.textContent = "no models loaded";
  updatePredictButton();
}

function tickedModels() {
  return [...$("models").querySelectorAll("input:checked")].map((i) => i.value);
}

function updatePredictButton() {
  $("predict").disabled = !state.view || tickedModels().length === 0;
}

// ------------------------------------------------------------------------------------- prediction

async function predictOne(modelId, scene) {
  const options = { covariances: true };
  const k = parseInt($("components").value, 10);
  if (k > 0) options.components = k;
  const started = performance.now();
  const response = await fetch("predict", {
    method: "POST",
    headers: { "Content-Type": "application/json", Accept: "application/json" },
    body: JSON.stringify({ scenes: [scene], model: modelId, options }),
  });
  const roundTripMs = performance.now() - started;
  const body = await response.json().catch(() => ({}));
  if (!response.ok) {
    const where = (body.errors || []).map((e) => `${e.path}: ${e.message}`).join("; ");
    return { model: modelId, error: `HTTP ${response.status}: ${body.message || response.statusText}${where ? ` (${where})` : ""}` };
  }
  return {
    model: modelId,
    prediction: body.scenes[0],
    timing: body.timing,
    serverTiming: parseServerTiming(response.headers.get("Server-Timing")),
    roundTripMs,
  };
}

async function predict() {
  const ids = tickedModels();
  if (!state.view || ids.length === 0) return;
  const { body } = splitRequest(state.doc); // the viewer extras never reach /predict
  const scene = body.scenes[state.index];
  $("predict").disabled = true;
  setStatus(`predicting with ${ids.join(", ")} ...`);
  try {
    state.results = await Promise.all(ids.map((id) => predictOne(id, scene)));
    const failed = state.results.filter((r) => r.error);
    setStatus(failed.map((r) => `${r.model}: ${r.error}`).join("\n"), failed.length > 0);
    refit();
    render();
    document.body.dataset.predicted = String(state.results.length - failed.length); // panels that succeeded
  } catch (err) {
    setStatus(`prediction failed: ${err.message}`, true);
  } finally {
    updatePredictButton();
    // for scripted use (tests): how many prediction rounds have completed
    document.body.dataset.predictions = String(Number(document.body.dataset.predictions || 0) + 1);
  }
}

// ---------------------------------------------------------------------------------------- drawing

function refit() {
  if (!state.view) return;
  state.box = bounds(state.view, state.results.filter((r) => r.prediction).map((r) => r.prediction));
  state.viewport = fitViewport(state.box);
}

const ms = (v) => (v == null ? "n/a" : `${Number(v).toFixed(1)} ms`);
const metres = (v) => (v == null ? "n/a" : `${v.toFixed(2)} m`);

function stats(dl, result) {
  const rows = [];
  if (result.error) rows.push(["error", result.error]);
  if (result.prediction) {
    if (state.view.hasGroundTruth) {
      const m = sceneMetrics(state.view, result.prediction);
      Object.assign(dl.dataset, { ade: String(m.ade ?? ""), fde: String(m.fde ?? "") }); // full precision
      rows.push(["ADE / FDE", `${metres(m.ade)} / ${metres(m.fde)} (mean over ${m.agents} / ${m.finalAgents} agents)`]);
      rows.push(["target", `${metres(m.targetAde)} / ${metres(m.targetFde)}`]);
    }
    const t = result.timing;
    rows.push(["server", `queue ${ms(t.queue_ms)}, inference ${ms(t.inference_ms)}, total ${ms(t.total_ms)}`]);
    rows.push(["batch", `${t.batch_size} agents in ${t.batch_scenes} scenes`]);
    const st = result.serverTiming;
    if (st.total) rows.push(["Server-Timing", `total ${ms(st.total.dur)}`]);
    rows.push(["round trip", ms(result.roundTripMs)]);
  }
  dl.replaceChildren(...rows.flatMap(([k, v]) => [Object.assign(document.createElement("dt"), { textContent: k }), Object.assign(document.createElement("dd"), { textContent: v })]));
}

// Rebuild the panels (one per model, or one for the bare scene), then draw them.
function render() {
  const panels = $("panels");
  state.panels = [];
  panels.replaceChildren();
  if (!state.view) return;
  const items = state.results.length ? state.results : [{ model: state.view.id || "scene" }];
  for (const result of items) {
    const node = $("panel-template").content.firstElementChild.cloneNode(true);
    node.dataset.model = result.model;
    node.querySelector(".model").textContent = result.model;
    if (result.prediction) node.querySelector(".backend").textContent = `(${result.prediction.backend})`;
    attachZoom(node.querySelector("svg"));
    stats(node.querySelector(".stats"), result);
    panels.appendChild(node);
    state.panels.push({ svg: node.querySelector("svg"), result });
  }
  redraw();
}

// Redraw every panel's SVG in place (time slider, zoom, pan).
function redraw() {
  const step = parseInt($("time").value, 10);
  const nStd = parseFloat($("nstd").value) || 2;
  $("time-label").textContent = `t0 + ${(step * DT).toFixed(1)} s`;
  const options = { step, nStd, viewport: state.viewport, imageUrl: imageUrl(), box: state.box };
  for (const { svg, result } of state.panels) renderPanel(svg, state.view, result.prediction || null, options);
}

function attachZoom(svg) {
  const local = (event) => {
    const pt = new DOMPoint(event.clientX, event.clientY).matrixTransform(svg.getScreenCTM().inverse());
    return [pt.x, pt.y];
  };
  svg.addEventListener("wheel", (event) => {
    event.preventDefault();
    const [sx, sy] = local(event);
    const [wx, wy] = toWorld(state.viewport, state.view.yAxis, sx, sy);
    const f = Math.exp(-event.deltaY * 0.0015);
    const vp = state.viewport;
    vp.scale *= f;
    vp.cx = wx - (wx - vp.cx) / f;
    vp.cy = wy - (wy - vp.cy) / f;
    redraw();
  });
  svg.addEventListener("pointerdown", (event) => {
    const start = local(event);
    const origin = { ...state.viewport };
    const sign = state.view.yAxis === "up" ? -1 : 1;
    const move = (e) => {
      const [sx, sy] = local(e);
      state.viewport.cx = origin.cx - (sx - start[0]) / origin.scale;
      state.viewport.cy = origin.cy - (sy - start[1]) / (sign * origin.scale);
      redraw();
    };
    const up = () => {
      window.removeEventListener("pointermove", move);
      window.removeEventListener("pointerup", up);
    };
    window.addEventListener("pointermove", move);
    window.addEventListener("pointerup", up);
  });
  svg.addEventListener("dblclick", () => {
    refit();
    redraw();
  });
}

// ------------------------------------------------------------------------------------------ setup

let timer = null;
function play() {
  if (timer) {
    clearInterval(timer);
    timer = null;
    $("play").textContent = "Play";
    return;
  }
  $("play").textContent = "Pause";
  const slider = $("time");
  if (Number(slider.value) >= HORIZON_STEPS) slider.value = "1";
  timer = setInterval(() => {
    slider.value = String((Number(slider.value) % HORIZON_STEPS) + 1);
    redraw();
    if (Number(slider.value) >= HORIZON_STEPS) play();
  }, 1000 * DT);
}

// An event handler that reports its error (synchronous or not) in the status line.
function guard(fn) {
  return async (...args) => {
    try {
      await fn(...args);
    } catch (err) {
      setStatus(err.message, true);
    }
  };
}

async function init() {
  $("example").addEventListener("change", guard((e) => e.target.value && loadExample(e.target.value)));
  $("upload").addEventListener("change", guard(async (e) => {
    const file = e.target.files[0];
    if (file) loadDoc(JSON.parse(await file.text()), null);
  }));
  $("use-json").addEventListener("click", guard(() => loadDoc(JSON.parse($("scene-json").value), state.imageBase)));
  $("scene-index").addEventListener("change", guard((e) => selectScene(parseInt(e.target.value, 10))));
  $("predict").addEventListener("click", guard(predict));
  $("time").addEventListener("input", redraw);
  $("nstd").addEventListener("change", redraw);
  $("play").addEventListener("click", play);
  try {
    const [examples, models] = await Promise.all([getJson("examples"), getJson("models")]);
    for (const ex of examples.examples) $("example").appendChild(new Option(`${ex.title} (${ex.road})`, ex.name));
    state.models = models.models;
    $("service-state").textContent = `${state.models.length} models loaded`;
    renderModels();
  } catch (err) {
    $("service-state").textContent = "service unreachable";
    setStatus(err.message, true);
  }
  document.body.dataset.ready = "true";
}

init();
