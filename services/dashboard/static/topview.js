/* The top view of the 7-D estimators: the x, y plane seen from above (world frame, z up, so
 * x to the right and y up), one metre as long on both axes. For each 7-D estimator its path
 * over the window, its position now inside its ±1σ ellipse and an arrow along its yaw; the
 * 7-D truth's path and heading (black); the camera's valid poses (purple dots). A close-up
 * beside it shows the same around the first estimator's position now, at the scale of its
 * ellipse (a centimetre wide in the plane when the camera sees the map).
 * Rows (services/dashboard/topview.py), columns as every series of the page:
 *   "top/state/<estimator>"  [[t...], [x...], [y...], [yaw...], [major...], [minor...], [angle...]]
 *   "top/truth", "top/camera"  [[t...], [x...], [y...], [yaw...]]
 * app.js calls render() with the columns of the window shown; window.PidroneTop is all this
 * file defines. Each <svg>'s scale is on its data-* attributes (for tests): px-per-m, x-min
 * and y-max (the plot area's top-left corner in metres), left and top (its offset in px).
 */
window.PidroneTop = (() => {
  "use strict";

  const SVG = "http://www.w3.org/2000/svg";
  const COLORS = {
    truth: "#000000",
    camera: "#9467bd",
    grid: "#e4e7ea",
    frame: "#9aa3ab",
    text: "#66707a",
    estimators: { ukf7d: "#1f77b4", ukf7d_student: "#2ca02c" },
    others: ["#8c564b", "#17becf", "#bcbd22", "#e377c2"],
  };
  const HEIGHT = 520;
  const MARGIN = { left: 56, right: 16, top: 12, bottom: 44 };
  const CLOSEUP_PX = 250;
  const MIN_SPAN_M = 1.0; // a hovering drone is shown in a metre, not blown up to its noise
  const MIN_CLOSEUP_M = 0.02;
  const PAD = 0.08; // of the span, around what is drawn
  const ARROW_PX = 30; // the heading arrows' length: a direction, not a distance
  const TICK_PX = 60; // the grid's spacing is the first 1, 2 or 5 × 10^k m at least this long

  const el = (name, attrs = {}, parent = null) => {
    const node = document.createElementNS(SVG, name);
    for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, String(value));
    if (parent) parent.appendChild(node);
    return node;
  };
  const text = (content, attrs, parent) => {
    const node = el("text", attrs, parent);
    node.textContent = content;
    return node;
  };
  const fixed = (value) => value.toFixed(1);
  const degreesOf = (yaw) => Math.round((yaw * 180) / Math.PI) || 0; // never "-0"
  const metres = (value) => `${(Math.abs(value) < 0.005 ? 0 : value).toFixed(2)} m`;

  /** The truth's [x, y, yaw] at time t: its row of that time (the server keeps the truth and
   * a simulated drone's estimates at the same instants), else between its two rows around t,
   * else its nearest; null without truth. */
  function truthAt(truth, t) {
    if (!truth) return null;
    const [ts, xs, ys, yaws] = truth;
    let i = 0;
    while (i < ts.length && ts[i] < t) i++;
    if (i === ts.length || ts[i] === t || i === 0) {
      const j = Math.min(i, ts.length - 1);
      return [xs[j], ys[j], yaws[j]];
    }
    const f = (t - ts[i - 1]) / (ts[i] - ts[i - 1]);
    const mix = (a, b) => a + f * (b - a);
    return [mix(xs[i - 1], xs[i]), mix(ys[i - 1], ys[i]), f < 0.5 ? yaws[i - 1] : yaws[i]];
  }

  function colourOf(name, index) {
    return COLORS.estimators[name] || COLORS.others[index % COLORS.others.length];
  }

  /** The first 1, 2 or 5 × 10^k metres at least `metres` long. */
  function niceStep(metres) {
    const decade = 10 ** Math.floor(Math.log10(metres));
    return [1, 2, 5, 10].map((m) => m * decade).find((step) => step >= metres * (1 - 1e-9));
  }

  /** A view of `width` × `height` px at `left`, `top` with the same scale on both axes,
   * centred on (cx, cy) m, at least `spanX` × `spanY` m: its px(x), py(y) and scale. */
  function view(left, top, width, height, cx, cy, spanX, spanY) {
    const mPerPx = Math.max(spanX / width, spanY / height);
    const pxPerM = 1 / mPerPx;
    const xMin = cx - (width * mPerPx) / 2;
    const yMax = cy + (height * mPerPx) / 2;
    return {
      left,
      top,
      width,
      height,
      pxPerM,
      xMin,
      yMax,
      px: (x) => left + (x - xMin) * pxPerM,
      py: (y) => top + (yMax - y) * pxPerM,
    };
  }

  /** The box (m) around every point [x, y, radius]. */
  function bounds(points) {
    let [x0, x1, y0, y1] = [Infinity, -Infinity, Infinity, -Infinity];
    for (const [x, y, r] of points) {
      x0 = Math.min(x0, x - r);
      x1 = Math.max(x1, x + r);
      y0 = Math.min(y0, y - r);
      y1 = Math.max(y1, y + r);
    }
    return Number.isFinite(x0) ? [x0, x1, y0, y1] : [-0.5, 0.5, -0.5, 0.5];
  }

  /** The clip path `clipId` of the view's plot area, and its scale on the <svg>'s data-*. */
  function clipTo(svg, v, clipId) {
    el("rect", rect(v), el("clipPath", { id: clipId }, el("defs", {}, svg)));
    Object.assign(svg.dataset, {
      pxPerM: String(v.pxPerM),
      xMin: String(v.xMin),
      yMax: String(v.yMax),
      left: String(v.left),
      top: String(v.top),
    });
  }

  const border = (svg, v) => el("rect", { ...rect(v), fill: "none", stroke: COLORS.frame }, svg);

  const rect = (v) => ({ x: v.left, y: v.top, width: v.width, height: v.height });

  function create(container, legend, closeupContainer) {
    const svg = el("svg", { class: "top-svg", role: "img", "aria-label": "top view" }, container);
    const closeup = el(
      "svg",
      { class: "top-closeup", role: "img", "aria-label": "close-up of the estimate now" },
      closeupContainer,
    );

    /** Draw it. `estimators`: [{name, rows}] in the order of the legend; `truth`, `camera`:
     * columns or null. Returns what was drawn, for the page's state. */
    function render({ estimators, truth, camera, width }) {
      const scene = { estimators, truth: truth && truth[0].length ? truth : null, camera };
      const w = Math.max(320, width);
      size(svg, w, HEIGHT);
      const plotW = w - MARGIN.left - MARGIN.right;
      const plotH = HEIGHT - MARGIN.top - MARGIN.bottom;
      const extents = [];
      const add = (xs, ys, r = () => 0) => xs.forEach((x, i) => extents.push([x, ys[i], r(i)]));
      for (const { rows } of estimators) add(rows[1], rows[2], (i) => rows[4][i]);
      if (scene.truth) add(truth[1], truth[2]);
      if (camera) add(camera[1], camera[2]);
      const [x0, x1, y0, y1] = bounds(extents);
      const grow = (span) => Math.max(span, MIN_SPAN_M) * (1 + 2 * PAD);
      const v = view(MARGIN.left, MARGIN.top, plotW, plotH, (x0 + x1) / 2, (y0 + y1) / 2, grow(x1 - x0), grow(y1 - y0));
      clipTo(svg, v, "top-clip");
      drawGrid(svg, v);
      drawScene(el("g", { "clip-path": "url(#top-clip)" }, svg), scene, v);
      border(svg, v);
      text("x (m)", { class: "top-axis-label", x: v.left + plotW / 2, y: HEIGHT - 8, "text-anchor": "middle", "font-size": 12 }, svg);
      const cy = v.top + plotH / 2;
      text("y (m)", { class: "top-axis-label", x: 14, y: cy, "text-anchor": "middle", "font-size": 12, transform: `rotate(-90 14 ${cy})` }, svg);

      renderCloseup(scene);
      renderLegend(scene);
      const drawn = { estimators: {}, truth: null, camera: camera ? camera[0].length : 0, pxPerM: v.pxPerM };
      for (const { name, rows } of estimators) {
        const last = rows[0].length - 1;
        if (last < 0) continue;
        const [, x, y, yaw, major, minor, angle] = rows.map((column) => column[last]);
        drawn.estimators[name] = { points: last + 1, x, y, yaw, major, minor, angle };
      }
      if (scene.truth) {
        const last = truth[0].length - 1;
        drawn.truth = { points: last + 1, x: truth[1][last], y: truth[2][last], yaw: truth[3][last] };
      }
      return drawn;
    }

    /** Around the first estimator's position now, ±3σ of the widest ellipse or twice the
     * distance to the truth wide, with a scale bar. */
    function renderCloseup(scene) {
      const first = scene.estimators.find(({ rows }) => rows[0].length);
      closeup.replaceChildren();
      closeupContainer.hidden = !first;
      if (!first) return;
      size(closeup, CLOSEUP_PX, CLOSEUP_PX + 22);
      const at = (rows) => rows[0].length - 1;
      const [cx, cy] = [first.rows[1][at(first.rows)], first.rows[2][at(first.rows)]];
      let span = MIN_CLOSEUP_M;
      for (const { rows } of scene.estimators) {
        if (rows[0].length) span = Math.max(span, 6 * rows[4][at(rows)]);
      }
      // the truth at the estimate's time: the newest truth may be a slot ahead of it
      const truth = truthAt(scene.truth, first.rows[0][at(first.rows)]);
      if (truth) span = Math.max(span, 3 * Math.hypot(truth[0] - cx, truth[1] - cy));
      const v = view(1, 1, CLOSEUP_PX - 2, CLOSEUP_PX - 2, cx, cy, span, span);
      clipTo(closeup, v, "top-closeup-clip");
      drawScene(el("g", { "clip-path": "url(#top-closeup-clip)" }, closeup), scene, v, truth);
      border(closeup, v);
      const bar = niceStep(span / 5);
      const [bx, by] = [v.left + 10, v.top + v.height - 12];
      const line = el("g", { class: "top-scale-bar", stroke: COLORS.text, "stroke-width": 1.5 }, closeup);
      el("line", { x1: bx, y1: by, x2: fixed(bx + bar * v.pxPerM), y2: by }, line);
      el("line", { x1: bx, y1: by - 4, x2: bx, y2: by + 4 }, line);
      el("line", { x1: fixed(bx + bar * v.pxPerM), y1: by - 4, x2: fixed(bx + bar * v.pxPerM), y2: by + 4 }, line);
      const label = bar >= 1 ? `${bar} m` : bar >= 0.01 ? `${Math.round(bar * 100)} cm` : `${Math.round(bar * 1000)} mm`;
      text(label, { x: bx, y: by - 7, "font-size": 11, fill: COLORS.text }, closeup);
      text(`close-up around ${first.name} now`, { x: 2, y: CLOSEUP_PX + 16, "font-size": 12, fill: COLORS.text }, closeup);
    }

    function renderLegend(scene) {
      const items = scene.estimators.map(({ name, rows }, index) => {
        const last = rows[0].length - 1;
        if (last < 0) return entry("line", colourOf(name, index), name, ["no 7-D state in the window"]);
        const [t, x, y, yaw, major, minor] = rows.map((column) => column[last]);
        const lines = [
          `x ${metres(x)}, y ${metres(y)}, ψ ${degreesOf(yaw)}°`,
          `±1σ ${(major * 100).toFixed(1)} × ${centimetres(minor)}`,
        ];
        const truth = truthAt(scene.truth, t);
        if (truth) lines[1] += ` · ${centimetres(Math.hypot(truth[0] - x, truth[1] - y))} from the truth`;
        return entry("line", colourOf(name, index), name, lines);
      });
      if (scene.truth) {
        const [, xs, ys, yaws] = scene.truth;
        const last = xs.length - 1;
        const values = `x ${metres(xs[last])}, y ${metres(ys[last])}, ψ ${degreesOf(yaws[last])}°`;
        items.push(entry("line", COLORS.truth, "ground truth", [values]));
      }
      if (scene.camera && scene.camera[0].length) {
        items.push(entry("dot", COLORS.camera, "camera poses", [`${scene.camera[0].length} valid in the window`]));
      }
      legend.replaceChildren(...items);
    }

    return { svg, closeup, render };
  }

  function size(svg, width, height) {
    svg.setAttribute("width", width);
    svg.setAttribute("height", height);
    svg.setAttribute("viewBox", `0 0 ${width} ${height}`);
    svg.replaceChildren();
  }

  const centimetres = (metres) => `${(metres * 100).toFixed(1)} cm`;

  /** A legend entry: its swatch, its name, and a line of numbers each. */
  function entry(kind, colour, name, lines) {
    const item = document.createElement("div");
    item.className = "top-legend-item";
    const swatch = document.createElement("span");
    swatch.className = `swatch ${kind}`;
    swatch.style.background = colour;
    const label = document.createElement("strong");
    label.textContent = name;
    item.append(swatch, label);
    for (const line of lines) {
      const numbers = document.createElement("span");
      numbers.className = "values";
      numbers.textContent = line;
      item.append(numbers);
    }
    return item;
  }

  /** The camera's dots, the truth and each estimator, in the view `v`; the truth's marker
   * at `truthNow` ([x, y, yaw]) when given, else at its newest row. */
  function drawScene(plot, { estimators, truth, camera }, v, truthNow = null) {
    const { px, py } = v;
    if (camera) {
      const dots = el("g", { class: "top-camera", fill: COLORS.camera, "fill-opacity": 0.55 }, plot);
      camera[1].forEach((x, i) => el("circle", { cx: fixed(px(x)), cy: fixed(py(camera[2][i])), r: 2.5 }, dots));
    }
    if (truth) {
      const group = el("g", { class: "top-truth" }, plot);
      path(group, truth[1], truth[2], v, { stroke: COLORS.truth, "stroke-width": 1.5 });
      const last = truth[0].length - 1;
      const [tx, ty, yaw] = truthNow || [truth[1][last], truth[2][last], truth[3][last]];
      const [x, y] = [px(tx), py(ty)];
      el("circle", { class: "top-position", cx: fixed(x), cy: fixed(y), r: 4, fill: "#fff", stroke: COLORS.truth, "stroke-width": 1.5 }, group);
      arrow(group, x, y, yaw, COLORS.truth);
    }
    estimators.forEach(({ name, rows }, index) => {
      const n = rows[0].length;
      if (!n) return;
      const colour = colourOf(name, index);
      const group = el("g", { class: "top-estimator", "data-estimator": name }, plot);
      path(group, rows[1], rows[2], v, { stroke: colour, "stroke-width": 1.6 });
      const last = n - 1;
      const [x, y] = [px(rows[1][last]), py(rows[2][last])];
      el("circle", { class: "top-position", cx: fixed(x), cy: fixed(y), r: 2.5, fill: colour }, group);
      const degrees = (-rows[6][last] * 180) / Math.PI; // y points down on the screen
      el("ellipse", {
        class: "top-ellipse",
        cx: fixed(x),
        cy: fixed(y),
        rx: (rows[4][last] * v.pxPerM).toFixed(2),
        ry: (rows[5][last] * v.pxPerM).toFixed(2),
        transform: `rotate(${degrees.toFixed(2)} ${fixed(x)} ${fixed(y)})`,
        fill: colour,
        "fill-opacity": 0.15,
        stroke: colour,
        "stroke-width": 1.5,
      }, group);
      arrow(group, x, y, rows[3][last], colour);
    });
  }

  function path(parent, xs, ys, { px, py }, attrs) {
    const points = xs.map((x, i) => `${fixed(px(x))},${fixed(py(ys[i]))}`).join(" ");
    return el("polyline", { class: "top-path", points, fill: "none", "stroke-linejoin": "round", ...attrs }, parent);
  }

  /** An arrow of ARROW_PX from (x, y) px along the yaw (counter-clockwise from +x). */
  function arrow(parent, x, y, yaw, colour) {
    const [dx, dy] = [Math.cos(yaw), -Math.sin(yaw)];
    const [tx, ty] = [x + ARROW_PX * dx, y + ARROW_PX * dy];
    const group = el("g", { class: "top-heading", stroke: colour, fill: colour }, parent);
    el("line", { x1: fixed(x), y1: fixed(y), x2: fixed(tx), y2: fixed(ty), "stroke-width": 2 }, group);
    const [bx, by] = [tx - 8 * dx, ty - 8 * dy]; // the head's base, 8 px back, 4 px each side
    const head = [
      [tx, ty],
      [bx - 4 * dy, by + 4 * dx],
      [bx + 4 * dy, by - 4 * dx],
    ];
    el("polygon", { points: head.map(([a, b]) => `${fixed(a)},${fixed(b)}`).join(" "), "stroke-width": 0 }, group);
  }

  /** Grid lines and their labels, one step on both axes (the same metres per pixel). */
  function drawGrid(svg, v) {
    const step = niceStep(TICK_PX / v.pxPerM);
    const digits = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
    const grid = el("g", { class: "top-grid", stroke: COLORS.grid, "stroke-width": 1 }, svg);
    const labels = el("g", { class: "top-ticks", fill: COLORS.text, "font-size": 11 }, svg);
    const xMax = v.xMin + v.width / v.pxPerM;
    const yMin = v.yMax - v.height / v.pxPerM;
    for (let k = Math.ceil(v.xMin / step); k * step <= xMax; k++) {
      const value = (k * step).toFixed(digits);
      const x = fixed(v.px(k * step));
      el("line", { x1: x, x2: x, y1: v.top, y2: v.top + v.height }, grid);
      text(value, { class: "top-tick-x", x, y: v.top + v.height + 15, "text-anchor": "middle", "data-value": value }, labels);
    }
    for (let k = Math.ceil(yMin / step); k * step <= v.yMax; k++) {
      const value = (k * step).toFixed(digits);
      const y = v.py(k * step);
      el("line", { x1: v.left, x2: v.left + v.width, y1: fixed(y), y2: fixed(y) }, grid);
      text(value, { class: "top-tick-y", x: v.left - 6, y: fixed(y + 4), "text-anchor": "end", "data-value": value }, labels);
    }
  }

  const EXPLAIN =
    "Seen from above (world frame: x to the right, y up, one metre as long on both axes): each " +
    "7-D estimate's path over the window, its position now inside its ±1σ ellipse (from the x, y " +
    "block of its covariance) and an arrow along its yaw; the true path and heading in black " +
    "(simulation only) and the camera's valid poses as purple dots. The close-up shows the " +
    "ellipse to scale around the estimate now: a consistent filter's holds the truth about " +
    "two times in five (39 % of a 2-D Gaussian lies inside its 1σ ellipse).";

  return { create, EXPLAIN };
})();
