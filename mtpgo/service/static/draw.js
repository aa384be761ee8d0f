// SVG drawing of one panel: road, agents, ground truth, a model's mixture up to the slider's step.
// Elements carry classes and data attributes (path.mean[data-agent][data-component], ellipse.cov,
// path.history, path.truth) so that tests and users can find them.

import { agentKey } from "./scene.js";

const SVG = "http://www.w3.org/2000/svg";
export const WIDTH = 800;
export const HEIGHT = 560;
const MARGIN = 8; // [m]
const MIN_ALPHA = 0.15;
export const COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#e377c2", "#8c564b", "#bcbd22", "#7f7f7f"];

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

const fmt = (v) => (Math.round(v * 1000) / 1000).toString();
const pathData = (pts) => pts.map((p, i) => `${i ? "L" : "M"}${fmt(p[0])},${fmt(p[1])}`).join("");

export function colourMap(view) {
  return new Map(view.agents.map((a, i) => [a.key, COLOURS[i % COLOURS.length]]));
}

// World bounding box [xmin, xmax, ymin, ymax] of everything a set of panels draws.
export function bounds(view, predictions) {
  const pts = [];
  for (const a of view.agents) {
    pts.push(...a.xy);
    if (a.future) pts.push(...a.future.xy);
  }
  for (const p of predictions) for (const a of p.agents) for (const c of a.components) pts.push(...c.means);
  if (view.roadType === "roundabout" && view.ring) {
    const [cx, cy] = view.road.centre;
    const r = view.ring[1];
    pts.push([cx - r, cy - r], [cx + r, cy + r]);
  }
  const xs = pts.map((p) => p[0]);
  const ys = pts.map((p) => p[1]);
  return [Math.min(...xs) - MARGIN, Math.max(...xs) + MARGIN, Math.min(...ys) - MARGIN, Math.max(...ys) + MARGIN];
}

// The initial viewport {cx, cy, scale [px/m]} that fits a bounding box.
export function fitViewport(box) {
  const [x0, x1, y0, y1] = box;
  return { cx: (x0 + x1) / 2, cy: (y0 + y1) / 2, scale: Math.min(WIDTH / (x1 - x0), HEIGHT / (y1 - y0)) };
}

// Screen (viewBox) coordinates -> world, for zoom about the cursor.
export function toWorld(viewport, yAxis, sx, sy) {
  const sign = yAxis === "up" ? -1 : 1;
  return [viewport.cx + (sx - WIDTH / 2) / viewport.scale, viewport.cy + (sy - HEIGHT / 2) / (sign * viewport.scale)];
}

// The drawn road (lane markings, or ring and island), with the background image on top when there is
// one: the image hides the drawing where it loads and the drawing remains where it does not.
function drawRoad(g, view, imageUrl, box) {
  const road = el("g", { class: "road" }, g);
  if (view.roadType === "highway") {
    const marks = [...view.road.lane_markings].sort((a, b) => a - b);
    const [x0, x1] = [box[0] - 1000, box[1] + 1000];
    marks.forEach((y, i) => {
      const edge = i === 0 || i === marks.length - 1;
      el("path", { class: edge ? "marking edge" : "marking", d: `M${x0},${y}L${x1},${y}` }, road);
    });
  } else {
    const [cx, cy] = view.road.centre;
    if (view.ring) {
      el("circle", { class: "ring", cx, cy, r: view.ring[1] }, road);
      el("circle", { class: "island", cx, cy, r: view.ring[0] }, road);
    }
    const s = 1.5;
    el("path", { class: "centre", d: `M${cx - s},${cy}L${cx + s},${cy}M${cx},${cy - s}L${cx},${cy + s}` }, road);
  }
  const bg = view.background;
  if (bg && imageUrl) {
    const [x0, x1, y0, y1] = bg.extent;
    const attrs = { class: "background", href: imageUrl, x: x0, width: x1 - x0, height: y1 - y0, preserveAspectRatio: "none" };
    if (view.yAxis === "up") Object.assign(attrs, { y: -y1, transform: "scale(1,-1)" }); // first row at the top
    else attrs.y = y0;
    el("image", attrs, road);
  }
}

function box(a) {
  const c = Math.cos(a.heading);
  const s = Math.sin(a.heading);
  const [x, y] = a.xy[a.xy.length - 1];
  return [[1, 1], [1, -1], [-1, -1], [-1, 1]].map(([u, v]) => {
    const dx = (u * a.length) / 2;
    const dy = (v * a.width) / 2;
    return [x + c * dx - s * dy, y + s * dx + c * dy];
  });
}

function drawAgents(g, view, colours, step) {
  const layer = el("g", { class: "agents" }, g);
  const truth = el("g", { class: "truths" }, g);
  for (const a of view.agents) {
    const target = a.key === view.target;
    const colour = colours.get(a.key);
    el("path", { class: target ? "history target" : "history", "data-agent": a.key, d: pathData(a.xy), stroke: colour }, layer);
    el("path", { class: target ? "box target" : "box", "data-agent": a.key, d: `${pathData(box(a))}Z`, fill: colour }, layer);
    if (!a.future || a.future.xy.length === 0) continue;
    el("path", { class: "truth", "data-agent": a.key, d: pathData(a.future.xy) }, truth);
    const t = view.t0 + 0.2 * step;
    const i = a.future.t.findIndex((ti) => Math.abs(ti - t) < 1e-3);
    if (step > 0 && i >= 0) el("circle", { class: "truth-now", "data-agent": a.key, cx: a.future.xy[i][0], cy: a.future.xy[i][1], r: 0.6 }, truth);
  }
}

// Ellipse of (x - mu)^T S^-1 (x - mu) = n^2 for a 2x2 covariance S: semi-axes n sqrt(lambda).
export function ellipseOf(cov, nStd) {
  const a = cov[0][0];
  const b = 0.5 * (cov[0][1] + cov[1][0]);
  const d = cov[1][1];
  const half = Math.sqrt(((a - d) / 2) ** 2 + b * b);
  const l1 = Math.max((a + d) / 2 + half, 0);
  const l2 = Math.max((a + d) / 2 - half, 0);
  const angle = (Math.atan2(l1 - a, b) * 180) / Math.PI; // major axis direction
  return { rx: nStd * Math.sqrt(l1), ry: nStd * Math.sqrt(l2), angle: b === 0 && a >= d ? 0 : b === 0 ? 90 : angle };
}

function drawPrediction(g, prediction, colours, step, nStd) {
  const covLayer = el("g", { class: "covariances" }, g);
  const meanLayer = el("g", { class: "means" }, g);
  for (const agent of prediction.agents) {
    const key = agentKey(agent.id);
    const colour = colours.get(key) || "#555";
    const top = Math.max(...agent.components.map((c) => c.weight)) || 1;
    agent.components.forEach((c, j) => {
      const alpha = MIN_ALPHA + ((1 - MIN_ALPHA) * c.weight) / top;
      const pts = c.means.slice(0, Math.max(step, 1));
      const attrs = { class: "mean", "data-agent": key, "data-component": j, "data-weight": c.weight, stroke: colour };
      el("path", { ...attrs, d: pathData(pts), "stroke-opacity": fmt(alpha) }, meanLayer);
      if (!c.covariances || step < 1) return;
      const [mx, my] = c.means[step - 1];
      const e = ellipseOf(c.covariances[step - 1], nStd);
      el("ellipse", {
        class: "cov", "data-agent": key, "data-component": j, cx: fmt(mx), cy: fmt(my), rx: fmt(e.rx), ry: fmt(e.ry),
        transform: `rotate(${fmt(e.angle)} ${fmt(mx)} ${fmt(my)})`, fill: colour, stroke: colour,
        "fill-opacity": fmt(0.3 * alpha), "stroke-opacity": fmt(alpha),
      }, covLayer);
    });
  }
}

// Draw one panel into `svg`: the scene and (when given) one model's prediction, up to `step` (1..25).
export function renderPanel(svg, view, prediction, { step, nStd, viewport, imageUrl, box: fitBox }) {
  svg.replaceChildren();
  svg.setAttribute("viewBox", `0 0 ${WIDTH} ${HEIGHT}`);
  const sy = view.yAxis === "up" ? -viewport.scale : viewport.scale;
  const tx = WIDTH / 2 - viewport.scale * viewport.cx;
  const ty = HEIGHT / 2 - sy * viewport.cy;
  const world = el("g", { class: "world", transform: `matrix(${viewport.scale} 0 0 ${sy} ${tx} ${ty})` }, svg);
  drawRoad(world, view, imageUrl, fitBox);
  const colours = colourMap(view);
  if (prediction) drawPrediction(world, prediction, colours, step, nStd);
  drawAgents(world, view, colours, step);
  // scale bar: 10 m
  const bar = el("g", { class: "scalebar" }, svg);
  const len = 10 * viewport.scale;
  el("path", { d: `M16,${HEIGHT - 16}h${fmt(len)}` }, bar);
  el("text", { x: 16, y: HEIGHT - 22 }, bar).textContent = "10 m";
}
