// Scene files of the viewer: split off the viewer-only extras, read agents, compute ADE/FDE.
// Mirrors mtpgo/viz/scenefile.py (the Python side of the same format).

export const VIEWER_KEY = "viewer";
export const DT = 0.2;
export const HORIZON_STEPS = 25;
const TIME_TOLERANCE = 1e-3; // [s] matching ground-truth stamps to predicted ones

export const agentKey = (id) => String(id);

// {body, extras}: the /predict body ({"scenes": [...]}) without any "viewer" key, and per-scene extras.
export function splitRequest(doc) {
  if (doc === null || typeof doc !== "object" || Array.isArray(doc)) {
    throw new Error("a scene file must be a JSON object");
  }
  let body;
  if ("scenes" in doc) body = structuredClone(doc);
  else if ("agents" in doc) body = { scenes: [structuredClone(doc)] };
  else throw new Error(`a scene file needs "scenes" or "agents" at the top level, got keys ${Object.keys(doc).join(", ")}`);
  delete body[VIEWER_KEY];
  if (!Array.isArray(body.scenes) || body.scenes.length === 0) {
    throw new Error('"scenes" must be a non-empty list of scene objects');
  }
  const extras = body.scenes.map((scene, i) => {
    if (scene === null || typeof scene !== "object") throw new Error(`scenes[${i}] must be an object`);
    const extra = scene[VIEWER_KEY] || {};
    delete scene[VIEWER_KEY];
    return extra;
  });
  return { body, extras };
}

function heading(states, xy) {
  const last = states[states.length - 1];
  if (last.heading !== undefined && last.heading !== null) return last.heading;
  if (last.vx != null && last.vy != null && Math.hypot(last.vx, last.vy) > 1e-6) return Math.atan2(last.vy, last.vx);
  for (let i = xy.length - 1; i > 0; i--) {
    const dx = xy[i][0] - xy[i - 1][0];
    const dy = xy[i][1] - xy[i - 1][1];
    if (Math.hypot(dx, dy) > 1e-6) return Math.atan2(dy, dx);
  }
  return 0;
}

// The drawable view of scene `index` of a scene file.
export function sceneView(doc, index = 0) {
  const { body, extras } = splitRequest(doc);
  if (index < 0 || index >= body.scenes.length) {
    throw new Error(`scene index ${index} out of range: the file has ${body.scenes.length} scenes`);
  }
  const scene = body.scenes[index];
  const extra = extras[index];
  if (!scene.road || !Array.isArray(scene.agents) || scene.agents.length === 0) {
    throw new Error(`scenes[${index}] needs "road" and a non-empty "agents" list`);
  }
  const truths = new Map((extra.ground_truth || []).map((g) => [agentKey(g.id), g.future]));
  const agents = scene.agents.map((a) => {
    const xy = a.history.map((s) => [s.x, s.y]);
    const future = truths.get(agentKey(a.id));
    return {
      id: a.id,
      key: agentKey(a.id),
      cls: a.class || "car",
      length: a.length,
      width: a.width,
      t: a.history.map((s) => s.t),
      xy,
      heading: heading(a.history, xy),
      future: future ? { t: future.map((r) => r[0]), xy: future.map((r) => [r[1], r[2]]) } : null,
    };
  });
  const target = scene.target ?? agents[0].id;
  return {
    id: scene.id ?? null,
    road: scene.road,
    roadType: scene.road.type,
    yAxis: scene.y_axis || "up",
    agents,
    target: agentKey(target),
    t0: Math.max(...agents.map((a) => a.t[a.t.length - 1])),
    background: extra.background || null,
    ring: extra.ring || (scene.road.inner_radius != null ? [scene.road.inner_radius, scene.road.outer_radius] : null),
    source: extra.source || {},
    hasGroundTruth: agents.some((a) => a.future && a.future.t.length > 0),
    scene,
  };
}

function bestMeans(agentPrediction) {
  let best = agentPrediction.components[0];
  for (const c of agentPrediction.components) if (c.weight > best.weight) best = c;
  return best.means;
}

// [ade, fde] of one agent's largest-weight component (null where undefined).
export function adeFde(agentPrediction, timestamps, track) {
  if (!track.future || track.future.t.length === 0) return [null, null];
  const means = bestMeans(agentPrediction);
  const errors = [];
  let fde = null;
  track.future.t.forEach((t, i) => {
    let step = 0;
    for (let k = 1; k < timestamps.length; k++) {
      if (Math.abs(timestamps[k] - t) < Math.abs(timestamps[step] - t)) step = k;
    }
    if (Math.abs(timestamps[step] - t) > TIME_TOLERANCE) return;
    const e = Math.hypot(means[step][0] - track.future.xy[i][0], means[step][1] - track.future.xy[i][1]);
    errors.push(e);
    if (step === timestamps.length - 1 && fde === null) fde = e;
  });
  if (errors.length === 0) return [null, null];
  return [errors.reduce((s, e) => s + e, 0) / errors.length, fde];
}

const mean = (xs) => (xs.length ? xs.reduce((s, v) => s + v, 0) / xs.length : null);

// Mean ADE/FDE over the agents of one predicted scene that have ground truth, and the target's own.
export function sceneMetrics(view, prediction) {
  const tracks = new Map(view.agents.map((a) => [a.key, a]));
  const stamps = prediction.timestamps || Array.from({ length: HORIZON_STEPS }, (_, k) => view.t0 + DT * (k + 1));
  const ades = [];
  const fdes = [];
  let target = [null, null];
  for (const agent of prediction.agents) {
    const track = tracks.get(agentKey(agent.id));
    if (!track) continue;
    const [ade, fde] = adeFde(agent, stamps, track);
    if (ade !== null) ades.push(ade);
    if (fde !== null) fdes.push(fde);
    if (agentKey(agent.id) === view.target) target = [ade, fde];
  }
  return { ade: mean(ades), fde: mean(fdes), agents: ades.length, finalAgents: fdes.length, targetAde: target[0], targetFde: target[1] };
}

// Parse a Server-Timing header into {name: {dur, desc}}.
export function parseServerTiming(header) {
  const out = {};
  if (!header) return out;
  for (const part of header.split(",")) {
    const [name, ...params] = part.trim().split(";");
    if (!name) continue;
    const entry = {};
    for (const p of params) {
      const [k, v] = p.trim().split("=");
      entry[k] = k === "dur" ? Number(v) : (v || "").replace(/^"|"$/g, "");
    }
    out[name.trim()] = entry;
  }
  return out;
}
