/* The pidrone dashboard page: one WebSocket to the dashboard server, two uPlot charts.
 *
 * Server to page (JSON text frames):
 *   hello    {protocol, history_s, stale_after_s, drones, default_drone}
 *   history  {drone, series}        the drone this page now shows and its last history_s seconds
 *   data     {drone, sent, series}  new rows, every ~75 ms
 *   status   {drones: {name: {estimators, estimators_7d, keys, coverage}}, client, ...}  every second
 *   error    {error}                what was wrong with the last message from this page
 * series: {"range": [[t...], [z...]], "truth": [[t...], [z...]],
 *          "state/<estimator>": [[t...], [z...], [sigma...]],
 *          "analysis/<estimator>": [[t...], [error...], [stddev...]],
 *          "nis/<estimator>": [[t...], [nis...], [running mean...]],
 *          "top/state/<estimator>", "top/truth", "top/camera": the top view's (static/topview.js)},
 * t in header seconds.
 * The UKF Analysis view shows the error against truth, or NIS where there is no truth (the
 * drone's status says which: view "analysis" or "nis"; the NIS chart is static/nis.js). The
 * top view shows only on a drone with a 7-D estimator (its status's estimators_7d).
 * Page to server: {"subscribe": "<drone>"}.
 *
 * window.__dashboard (and data-* attributes of <body>) expose what is drawn, and
 * window.__dashboardCharts the uPlot instances, for tests.
 */
(() => {
  "use strict";

  const COLORS = {
    range: "#ff7f0e",
    truth: "#000000",
    ema: "#e377c2",
    ukf: "#1f77b4",
    band: "rgba(31, 119, 180, 0.22)",
    bandEdge: "rgba(31, 119, 180, 0.45)",
    companion: "#2ca02c",
    companionBand: "rgba(44, 160, 44, 0.16)",
    companionEdge: "rgba(44, 160, 44, 0.40)",
    error: "#ff7f0e",
    sigma1: "rgba(31, 119, 180, 0.30)",
    sigma2: "rgba(31, 119, 180, 0.12)",
  };
  const PREFERRED_UKF = ["ukf2d_student", "ukf2d"];
  // The student's filter and the reference: when both publish, Height Readings draws the one
  // picked in blue and the other beside it in green (the comparison the check-off judges).
  const PAIR = ["ukf2d_student", "ukf2d"];
  const RENDER_EVERY_MS = 100;
  const RECONNECT_MS = [500, 1000, 2000, 4000];
  const CLOCK_RESTART_S = 1.0;
  const COVERAGE_TARGET = 0.68;
  const COVERAGE_TOLERANCE = 0.08;

  const $ = (id) => document.getElementById(id);

  const state = {
    connected: false,
    drone: null, // the drone shown
    drones: [],
    estimators: [],
    ukf: null, // the UKF estimator shown
    ukfChoice: null, // the one picked in the selector, kept while it publishes
    companion: null, // the other of PAIR, drawn beside the UKF when both publish
    view: "analysis", // what UKF Analysis shows: "analysis" (vs truth) or "nis" (no truth)
    nisConfig: { window: 50, band: [0.647, 1.428], bound: 3.841 }, // the hello frame's
    windowS: 30,
    paused: false,
    zoomed: false,
    historyS: 60,
    staleAfterS: 2,
    frames: 0,
    lagMs: null,
    points: { range: 0, truth: 0, ukf: 0, companion: 0, ema: 0, error: 0, nis: 0 },
    stale: [], // keys of the shown drone silent for more than staleAfterS
    top: { estimators: [], drawn: null }, // the 7-D estimators and what the top view drew
    status: null,
  };
  window.__dashboard = state;

  // Per series of the shown drone: columns [t[], v1[], ...].
  let buffers = new Map();
  let dirty = true;
  let socket = null;
  let reconnects = 0;

  // -- data -------------------------------------------------------------------------------
  function lowerBound(values, x) {
    let lo = 0;
    let hi = values.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (values[mid] < x) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }

  function resetBuffers() {
    buffers = new Map();
    dirty = true;
  }

  function appendSeries(series) {
    for (const [name, columns] of Object.entries(series)) {
      const n = columns[0].length;
      if (!n) continue;
      let buffer = buffers.get(name);
      if (buffer && columns[0][0] < buffer[0][buffer[0].length - 1] - CLOCK_RESTART_S) {
        resetBuffers(); // the drone's clock started over: the old rows no longer line up
        buffer = undefined;
      }
      if (!buffer) {
        buffer = columns.map(() => []);
        buffers.set(name, buffer);
      }
      for (let c = 0; c < columns.length; c++) {
        const target = buffer[c];
        const source = columns[c];
        for (let i = 0; i < n; i++) target.push(source[i]);
      }
    }
    dirty = true;
  }

  function latestTime() {
    let latest = null;
    for (const buffer of buffers.values()) {
      const ts = buffer[0];
      if (ts.length && (latest === null || ts[ts.length - 1] > latest)) latest = ts[ts.length - 1];
    }
    return latest;
  }

  function forgetBefore(cutoff) {
    for (const buffer of buffers.values()) {
      const i = lowerBound(buffer[0], cutoff);
      if (i > 0) for (const column of buffer) column.splice(0, i);
    }
  }

  /** Columns of ``name`` from time t0 on; ``arity`` empty columns when there are none. */
  function since(name, t0, arity) {
    const buffer = buffers.get(name);
    if (!buffer) return Array.from({ length: arity }, () => []);
    const i = lowerBound(buffer[0], t0);
    return buffer.map((column) => column.slice(i));
  }

  // -- charts -----------------------------------------------------------------------------
  const line = (label, stroke, width, extra = {}) => ({
    label,
    stroke,
    width,
    spanGaps: true,
    points: { show: false },
    ...extra,
  });
  const edge = (label, stroke) => line(label, stroke, 0.5, { class: "edge" });

  function chartOptions(height, series, bands, yLabel) {
    return {
      width: chartWidth(),
      height,
      scales: { x: { time: true } },
      series: [{}, ...series],
      bands,
      axes: [{}, { label: yLabel, size: 60 }],
      cursor: { sync: { key: "pidrone" }, drag: { x: true, y: false } },
      hooks: { setSelect: [onZoom] },
    };
  }

  const heightChart = new uPlot(
    chartOptions(
      330,
      [
        {
          label: "raw range",
          stroke: COLORS.range,
          paths: () => null,
          points: { show: true, size: 3, width: 0, fill: COLORS.range, stroke: COLORS.range },
        },
        edge("UKF +1σ", COLORS.bandEdge),
        edge("UKF −1σ", COLORS.bandEdge),
        edge("other +1σ", COLORS.companionEdge),
        edge("other −1σ", COLORS.companionEdge),
        line("ground truth", COLORS.truth, 1.5),
        line("EMA", COLORS.ema, 1.2),
        line("other UKF", COLORS.companion, 1.4, { class: "absent" }),
        line("UKF", COLORS.ukf, 1.6),
      ],
      [
        { series: [2, 3], fill: COLORS.band },
        { series: [4, 5], fill: COLORS.companionBand },
      ],
      "height (m)",
    ),
    [[], [], [], [], [], [], [], [], [], []],
    $("height-chart"),
  );

  const analysisChart = new uPlot(
    chartOptions(
      250,
      [
        edge("+2σ", COLORS.sigma2),
        edge("−2σ", COLORS.sigma2),
        edge("+1σ", COLORS.sigma1),
        edge("−1σ", COLORS.sigma1),
        line("error vs truth", COLORS.error, 1.2),
      ],
      [
        { series: [1, 2], fill: COLORS.sigma2 },
        { series: [3, 4], fill: COLORS.sigma1 },
      ],
      "error (m)",
    ),
    [[], [], [], [], [], []],
    $("analysis-chart"),
  );
  const HEIGHT_COMPANION = 8; // heightChart's series: the companion's line, then the UKF's
  const HEIGHT_UKF = 9;

  /** A legend entry's text (uPlot draws its labels once, from the options). */
  function setLegendLabel(chart, index, text) {
    const label = chart.root.querySelectorAll(".u-legend .u-series")[index]?.querySelector(".u-label");
    if (label && label.textContent !== text) label.textContent = text;
  }

  const nisView = PidroneNis.create($("nis-chart"), { chartOptions, line, edge, setLegendLabel });
  const charts = [heightChart, analysisChart, nisView.chart];
  const topView = PidroneTop.create($("top-chart"), $("top-legend"), $("top-closeup"));
  $("top-explain").textContent = PidroneTop.EXPLAIN;
  window.__dashboardCharts = { height: heightChart, analysis: analysisChart, nis: nisView.chart };

  function chartWidth() {
    const main = document.querySelector("main");
    return Math.max(320, (main ? main.clientWidth : window.innerWidth) - 60);
  }

  function onZoom(chart) {
    if (chart.select.width <= 0) return;
    const min = chart.posToVal(chart.select.left, "x");
    const max = chart.posToVal(chart.select.left + chart.select.width, "x");
    // a hidden chart (the analysis view not shown) is handed the selection too, without a size
    if (!Number.isFinite(min) || !Number.isFinite(max)) return;
    state.zoomed = true;
    for (const other of charts) if (other !== chart) other.setScale("x", { min, max });
    renderControls();
  }

  for (const chart of charts) {
    chart.over.addEventListener("dblclick", () => {
      state.zoomed = false;
      dirty = true;
      renderControls();
    });
  }

  window.addEventListener("resize", () => {
    for (const chart of charts) chart.setSize({ width: chartWidth(), height: chart.height });
    dirty = true; // the top view is drawn to its width
  });

  function render() {
    const latest = latestTime();
    if (latest !== null) forgetBefore(latest - state.historyS - CLOCK_RESTART_S);
    if (state.paused || state.zoomed) return;
    const end = latest === null ? Date.now() / 1000 : latest;
    const t0 = end - state.windowS;
    const ukf = state.ukf;
    const range = since("range", t0, 2);
    const truth = since("truth", t0, 2);
    const ema = since("state/ema", t0, 3);
    const [ut, uz, us] = ukf ? since(`state/${ukf}`, t0, 3) : [[], [], []];
    const [ct, cz, cs] = state.companion ? since(`state/${state.companion}`, t0, 3) : [[], [], []];
    const [at, ae, as] = ukf ? since(`analysis/${ukf}`, t0, 3) : [[], [], []];
    const band = (ts, zs, ss) => [ts, zs.map((z, i) => z + ss[i]), zs.map((z, i) => z - ss[i])];

    const heightData = uPlot.join([
      [range[0], range[1]],
      band(ut, uz, us),
      band(ct, cz, cs),
      [truth[0], truth[1]],
      [ema[0], ema[1]],
      [ct, cz],
      [ut, uz],
    ]);
    const analysisData = uPlot.join([
      [
        at,
        as.map((s) => 2 * s),
        as.map((s) => -2 * s),
        as,
        as.map((s) => -s),
        ae,
      ],
    ]);
    const nis = state.view === "nis" && ukf ? since(`nis/${ukf}`, t0, 3) : [[], [], []];
    heightChart.batch(() => {
      heightChart.setData(heightData);
      heightChart.setScale("x", { min: t0, max: end });
    });
    const [shown, draw] =
      state.view === "nis"
        ? [nisView.chart, () => nisView.render(nis, state.nisConfig)]
        : [analysisChart, () => analysisChart.setData(analysisData)];
    let nisSummary = null;
    shown.batch(() => {
      nisSummary = draw();
      shown.setScale("x", { min: t0, max: end });
    });
    state.points = {
      range: range[0].length,
      truth: truth[0].length,
      ukf: ut.length,
      companion: ct.length,
      ema: ema[0].length,
      error: at.length,
      nis: nis[0].length,
    };
    document.body.dataset.points = JSON.stringify(state.points);
    if (state.view === "nis") renderNisCaption(nisSummary);
    else renderCoverage(ae, as);
    renderTop(t0);
  }

  /** The top view of the window from t0: every 7-D estimator, the 7-D truth, the poses. */
  function renderTop(t0) {
    if (!state.top.estimators.length) return;
    const present = (name, arity) => (buffers.has(name) ? since(name, t0, arity) : null);
    const layout = $("top-chart").parentElement;
    // beside its legend on a wide page, above it on a narrow one
    const width = layout.clientWidth >= 900 ? layout.clientWidth - 380 : layout.clientWidth;
    state.top.drawn = topView.render({
      estimators: state.top.estimators.map((name) => ({
        name,
        rows: since(`top/state/${name}`, t0, 7),
      })),
      truth: present("top/truth", 4),
      camera: present("top/camera", 4),
      width: Math.min(width, 900),
    });
    document.body.dataset.top = JSON.stringify(state.top.drawn);
  }

  function renderNisCaption(summary) {
    const box = $("coverage");
    if (!state.ukf) {
      box.textContent = "No UKF estimator publishes on this drone.";
      return;
    }
    const total = droneStatus()?.nis?.[state.ukf];
    box.innerHTML = PidroneNis.caption(summary, total, state.nisConfig, state.windowS, { percent });
  }

  /** Which of the UKF Analysis charts shows, and the legend of Height Readings' lines. */
  function renderView() {
    const nis = state.view === "nis";
    $("analysis-chart").hidden = nis;
    $("nis-chart").hidden = !nis;
    $("nis-explain").hidden = !nis;
    $("nis-explain").textContent = PidroneNis.EXPLAIN;
    document.body.dataset.view = state.view;
    setLegendLabel(heightChart, HEIGHT_UKF, state.ukf ? `UKF: ${state.ukf}` : "UKF");
    setLegendLabel(heightChart, HEIGHT_COMPANION, state.companion || "other UKF");
    const entry = heightChart.root.querySelectorAll(".u-legend .u-series")[HEIGHT_COMPANION];
    if (entry) entry.classList.toggle("absent", !state.companion);
  }

  function renderCoverage(errors, sigmas) {
    const box = $("coverage");
    if (!state.ukf) {
      box.textContent = "No UKF estimator publishes on this drone.";
      return;
    }
    let inside = 0;
    let counted = 0;
    for (let i = 0; i < errors.length; i++) {
      if (sigmas[i] > 0) {
        counted++;
        if (Math.abs(errors[i]) <= sigmas[i]) inside++;
      }
    }
    const parts = [];
    if (counted) {
      const share = inside / counted;
      const cls = Math.abs(share - COVERAGE_TARGET) <= COVERAGE_TOLERANCE ? "good" : "off";
      parts.push(
        `<strong class="${cls}" id="coverage-window">${percent(share)}</strong> of errors ` +
          `inside ±1σ over the last ${state.windowS} s (${counted.toLocaleString()} samples)`,
      );
    } else {
      parts.push(`no analysis samples for ${escapeHtml(state.ukf)} yet (is analytics running?)`);
    }
    const total = droneStatus()?.coverage?.[state.ukf];
    if (total && total.count) {
      parts.push(
        `${percent(total.inside / total.count)} since the dashboard started ` +
          `(${total.count.toLocaleString()})`,
      );
    }
    parts.push(`target ≈ ${percent(COVERAGE_TARGET, 0)}`);
    box.innerHTML = parts.join(" · ");
  }

  // -- status -----------------------------------------------------------------------------
  function droneStatus() {
    return state.status && state.drone ? state.status.drones[state.drone] : undefined;
  }

  function chooseUkf() {
    const candidates = state.estimators.filter((name) => name !== "ema");
    const pick =
      (state.ukfChoice && candidates.includes(state.ukfChoice) && state.ukfChoice) ||
      PREFERRED_UKF.find((name) => candidates.includes(name)) ||
      candidates[0] ||
      null;
    // the other of the pair when both publish and one of them is the one shown
    const companion = PAIR.includes(pick)
      ? PAIR.find((name) => name !== pick && candidates.includes(name)) || null
      : null;
    if (pick !== state.ukf || companion !== state.companion) {
      state.ukf = pick;
      state.companion = companion;
      dirty = true;
    }
    fillSelect($("ukf"), candidates, state.ukf, "(none)");
  }

  function fillSelect(select, values, selected, emptyLabel) {
    const wanted = values.length ? values : [""];
    const current = Array.from(select.options).map((o) => o.value);
    if (current.join("\n") !== wanted.join("\n")) {
      select.replaceChildren(
        ...wanted.map((value) => {
          const option = document.createElement("option");
          option.value = value;
          option.textContent = value || emptyLabel;
          return option;
        }),
      );
    }
    select.value = selected || "";
  }

  function renderStatus() {
    const status = state.status;
    const drones = status ? Object.keys(status.drones) : state.drones;
    if (state.drone && !drones.includes(state.drone)) drones.push(state.drone);
    state.drones = drones;
    fillSelect($("drone"), drones, state.drone, "(none yet)");
    $("waiting").hidden = drones.length > 0;

    const info = droneStatus();
    state.estimators = info ? info.estimators : [];
    const top = info?.estimators_7d || [];
    if (top.join() !== state.top.estimators.join()) {
      state.top = { estimators: top, drawn: null };
      dirty = true;
    }
    $("top-view").hidden = top.length === 0;
    const view = info?.view || "analysis";
    if (view !== state.view) {
      state.view = view;
      dirty = true;
    }
    chooseUkf();
    renderView();
    $("estimators").replaceChildren(
      ...state.estimators.map((name) => {
        const chip = document.createElement("span");
        chip.className = "chip";
        chip.textContent = name;
        return chip;
      }),
    );
    renderKeys(info ? info.keys : {});
    renderFooter();
  }

  function shortKey(key) {
    return key.split("/").slice(2).join("/");
  }

  function keyOrder(key) {
    const kinds = [
      "sensor/range",
      "sensor/imu",
      "sensor/flow",
      "sensor/camera_pose",
      "truth/state",
      "state/",
      "analysis/",
      "innovation/",
    ];
    const short = shortKey(key);
    const i = kinds.findIndex((kind) => short.startsWith(kind));
    return `${i < 0 ? 9 : i}${short}`;
  }

  function renderKeys(keys) {
    const names = Object.keys(keys).sort((a, b) => keyOrder(a).localeCompare(keyOrder(b)));
    state.stale = names.filter((key) => keys[key].age_s > state.staleAfterS);
    document.body.dataset.stale = JSON.stringify(state.stale.map(shortKey));
    $("keys")
      .querySelector("tbody")
      .replaceChildren(
        ...names.map((key) => {
          const info = keys[key];
          const stale = info.age_s > state.staleAfterS;
          const row = document.createElement("tr");
          const lost = info.lost || 0;
          // two publishers interleave their seqs: the "lost" are theirs, not the network's
          const shared = info.warning ? "shared" : "";
          const lossy = lost > 0 && !shared ? "lossy" : "";
          row.className = [stale ? "stale" : "", lossy, shared].join(" ").trim();
          row.dataset.key = key;
          row.dataset.lost = String(lost);
          row.dataset.publishers = String(info.publishers || 1);
          const restarts = info.restarts || 0;
          const cells = [
            shortKey(key),
            info.hz.toFixed(1),
            info.count.toLocaleString(),
            lost.toLocaleString(),
            stale ? `no data for ${Math.round(info.age_s)} s` : `${info.age_s.toFixed(1)} s ago`,
          ];
          cells.forEach((text, i) => {
            const cell = document.createElement("td");
            cell.textContent = text;
            if (i >= 1 && i <= 3) cell.className = "num";
            if (i === 0) cell.title = info.warning || key;
            if (i === 0 && info.warning) {
              const tag = document.createElement("span");
              tag.className = "tag";
              tag.textContent = `${info.publishers} publishers`;
              cell.append(" ", tag);
            }
            if (i === 3) {
              const share = info.expected ? ` (${((100 * lost) / info.expected).toFixed(2)} %)` : "";
              const again = restarts ? `; publisher restarted ${restarts}×` : "";
              const mixed = shared ? "; two publishers' seqs interleave, so most are not lost" : "";
              cell.title = `${lost} of ${info.expected || 0} lost by header.seq${share}${again}${mixed}`;
            }
            row.appendChild(cell);
          });
          return row;
        }),
      );
    // two publishers on one key: their rates add up and a filter fuses them as one sensor
    const warnings = names.map((key) => keys[key].warning).filter(Boolean);
    $("keys-warning").hidden = warnings.length === 0;
    $("keys-warning").replaceChildren(...warnings.map(warningLine));
    const heightKeys = ["sensor/range", "truth/state", "state/ema", `state/${state.ukf}`];
    if (state.companion) heightKeys.push(`state/${state.companion}`);
    staleBanner($("height-stale"), heightKeys, keys);
    const analysisKind = state.view === "nis" ? "innovation" : "analysis";
    staleBanner($("analysis-stale"), [`${analysisKind}/${state.ukf}`], keys);
    const topKeys = ["sensor/flow", "sensor/camera_pose", "truth/state7d"];
    staleBanner($("top-stale"), [...state.top.estimators.map((name) => `state/${name}`), ...topKeys], keys);
  }

  // The tools' one-line warning, its `command` parts as code.
  function warningLine(text) {
    const line = document.createElement("div");
    text.split("`").forEach((part, i) => {
      line.append(i % 2 ? Object.assign(document.createElement("code"), { textContent: part }) : part);
    });
    return line;
  }

  function staleBanner(banner, shortKeys, keys) {
    const silent = [];
    for (const short of shortKeys) {
      const key = `pidrone/${state.drone}/${short}`;
      const info = keys[key];
      if (info && info.age_s > state.staleAfterS) {
        silent.push(`${short}: no data for ${Math.round(info.age_s)} s`);
      }
    }
    banner.hidden = silent.length === 0;
    banner.textContent = silent.join(" · ");
  }

  function renderFooter() {
    const client = state.status ? state.status.client : null;
    const parts = [
      `${state.frames.toLocaleString()} frames received`,
      client ? `${client.frames_dropped.toLocaleString()} dropped by the server for this page` : "",
      state.lagMs === null ? "" : `newest reading ${Math.round(state.lagMs)} ms old on arrival`,
      state.status ? `${state.status.clients} page(s) connected` : "",
      state.status && state.status.bad_payloads
        ? `${state.status.bad_payloads} bad payload(s) refused`
        : "",
    ];
    $("footer").textContent = parts.filter(Boolean).join(" · ");
  }

  function renderControls() {
    for (const button of document.querySelectorAll("#windows button")) {
      button.setAttribute("aria-pressed", String(Number(button.dataset.window) === state.windowS));
    }
    $("pause").textContent = state.paused ? "Resume" : "Pause";
    $("pause").setAttribute("aria-pressed", String(state.paused));
    $("live").disabled = !state.paused && !state.zoomed;
    const mode = state.paused ? " · paused" : state.zoomed ? " · zoomed" : "";
    const what = state.drone ? `drone ${state.drone}` : "no drone yet";
    $("height-title").textContent = `${what} · last ${state.windowS} s${mode}`;
    const against = state.view === "nis" ? "innovations (no ground truth on the bus)" : "vs ground truth";
    $("analysis-title").textContent = state.ukf ? `${state.ukf} ${against}${mode}` : "";
    $("top-title").textContent = `${what} · the x, y plane over the last ${state.windowS} s${mode}`;
    document.body.dataset.drone = state.drone || "";
  }

  function setConnection(kind, retryMs) {
    const pill = $("connection");
    pill.className = `pill ${kind}`;
    pill.textContent =
      kind === "live"
        ? "live"
        : kind === "down"
          ? `disconnected: retrying in ${(retryMs / 1000).toFixed(1)} s`
          : "connecting…";
    document.body.dataset.state = kind;
  }

  // -- the connection ---------------------------------------------------------------------
  function showDrone(drone) {
    if (drone === state.drone) return;
    state.drone = drone;
    const url = new URL(location.href);
    url.searchParams.set("drone", drone);
    history.replaceState(null, "", url);
    renderStatus();
    renderControls();
  }

  function onFrame(frame) {
    switch (frame.type) {
      case "hello":
        state.historyS = frame.history_s;
        state.staleAfterS = frame.stale_after_s;
        if (frame.nis) state.nisConfig = frame.nis;
        if (!state.status) state.drones = frame.drones;
        renderStatus();
        break;
      case "history": // the server's answer to a subscription (or its choice of drone for us)
        showDrone(frame.drone);
        resetBuffers();
        appendSeries(frame.series);
        break;
      case "data":
        if (frame.drone !== state.drone) break; // sent before our last subscription took effect
        state.frames++;
        appendSeries(frame.series);
        state.lagMs = newestLagMs(frame.series);
        break;
      case "status":
        state.status = frame;
        renderStatus();
        renderControls();
        break;
      case "error":
        console.warn("dashboard server:", frame.error);
        break;
      default:
        console.warn("unknown frame type", frame.type);
    }
  }

  function newestLagMs(series) {
    let newest = null;
    for (const columns of Object.values(series)) {
      const ts = columns[0];
      if (ts.length && (newest === null || ts[ts.length - 1] > newest)) newest = ts[ts.length - 1];
    }
    return newest === null ? state.lagMs : Date.now() - newest * 1000;
  }

  function subscribe(drone) {
    if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify({ subscribe: drone }));
  }

  function connect() {
    const url = new URL("ws", location.href);
    url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
    setConnection("connecting");
    socket = new WebSocket(url);
    socket.onopen = () => {
      reconnects = 0;
      state.connected = true;
      setConnection("live");
      const wanted = state.drone || new URL(location.href).searchParams.get("drone");
      if (wanted) subscribe(wanted);
    };
    socket.onmessage = (event) => onFrame(JSON.parse(event.data));
    socket.onclose = () => {
      state.connected = false;
      const delay = RECONNECT_MS[Math.min(reconnects++, RECONNECT_MS.length - 1)];
      setConnection("down", delay);
      setTimeout(connect, delay);
    };
  }

  // -- controls ---------------------------------------------------------------------------
  $("drone").addEventListener("change", (event) => {
    const drone = event.target.value;
    if (!drone || drone === state.drone) return;
    resetBuffers();
    showDrone(drone);
    subscribe(drone);
  });
  $("ukf").addEventListener("change", (event) => {
    state.ukfChoice = event.target.value || null;
    chooseUkf();
    renderControls();
    dirty = true;
  });
  for (const button of document.querySelectorAll("#windows button")) {
    button.addEventListener("click", () => {
      state.windowS = Number(button.dataset.window);
      state.zoomed = false;
      dirty = true;
      renderControls();
    });
  }
  $("pause").addEventListener("click", () => {
    state.paused = !state.paused;
    dirty = true;
    renderControls();
  });
  $("live").addEventListener("click", () => {
    state.paused = false;
    state.zoomed = false;
    dirty = true;
    renderControls();
  });

  function percent(share, digits = 1) {
    return `${(share * 100).toFixed(digits)} %`;
  }

  function escapeHtml(text) {
    const span = document.createElement("span");
    span.textContent = text;
    return span.innerHTML;
  }

  setInterval(() => {
    if (dirty) {
      dirty = false;
      render();
    }
  }, RENDER_EVERY_MS);

  renderControls();
  renderStatus();
  connect();
})();
