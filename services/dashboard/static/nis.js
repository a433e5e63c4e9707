/* The UKF Analysis view without ground truth (a real drone): each update's normalised
 * innovation squared, NIS = y²/S, on a log scale, the 95 % line of one NIS, and the running
 * mean of the last `window` NIS values inside the band a consistent filter's mean keeps 95 %
 * of the time. The numbers come from the server's hello frame:
 *   nis {window: 50, band: [0.647, 1.428], bound: 3.841}
 * and the rows from the series "nis/<estimator>": [[t...], [nis...], [mean...]].
 * app.js makes the chart (its options, zoom and sizing are the other charts'), calls
 * render() when the view shows NIS and puts caption() above it; window.PidroneNis is all
 * this file defines.
 */
window.PidroneNis = (() => {
  "use strict";

  const COLORS = {
    nis: "rgba(255, 127, 14, 0.85)",
    mean: "#1f77b4",
    bound: "#d62728",
    band: "rgba(44, 160, 44, 0.30)",
    bandEdge: "rgba(44, 160, 44, 0.55)",
  };
  // NIS of a consistent filter is χ²(1): about 2.5 % of its values lie under 0.001, which
  // the log scale would stretch to the bottom; they are drawn at the floor instead.
  const FLOOR = 1e-3;
  const CEILING = 1e2; // a diverged filter's NIS is drawn at the top
  const DECADES = [1e-3, 1e-2, 1e-1, 1, 10, 100]; // grid lines: one a decade, not nine
  const TARGET_INSIDE = 0.95;
  const INSIDE_TOLERANCE = 0.03;

  /** The chart, made by app.js's `chartOptions(height, series, bands, yLabel)`. */
  function create(container, { chartOptions, line, edge, setLegendLabel }) {
    const options = chartOptions(
      250,
      [
        edge("mean band high", COLORS.bandEdge),
        edge("mean band low", COLORS.bandEdge),
        line("95 % bound", COLORS.bound, 1.2, { dash: [6, 4] }),
        {
          label: "NIS of each update",
          stroke: COLORS.nis,
          paths: () => null,
          points: { show: true, size: 3, width: 0, fill: COLORS.nis, stroke: COLORS.nis },
        },
        line("mean of the last updates", COLORS.mean, 2),
      ],
      [{ series: [1, 2], fill: COLORS.band }],
      "NIS (log scale)",
    );
    options.scales.y = { distr: 3, range: () => [FLOOR, CEILING] };
    options.axes[1] = { ...options.axes[1], splits: () => DECADES };
    const chart = new uPlot(options, [[], [], [], [], [], []], container);
    const draw = (rows, config) => {
      setLegendLabel(chart, 5, `mean of the last ${config.window}`);
      return render(chart, rows, config);
    };
    return { chart, render: draw };
  }

  const clip = (value) => Math.min(CEILING, Math.max(FLOOR, value));

  /** Draw `rows` ([t[], nis[], mean[]] of the window shown) and return what the caption
   * says: the newest running mean and the share of updates under the bound. */
  function render(chart, [ts, nis, means], { band, bound }) {
    chart.setData([
      ts,
      ts.map(() => band[1]),
      ts.map(() => band[0]),
      ts.map(() => bound),
      nis.map(clip),
      means.map(clip),
    ]);
    let inside = 0;
    for (const value of nis) if (value <= bound) inside++;
    return {
      count: nis.length,
      inside,
      mean: means.length ? means[means.length - 1] : null,
    };
  }

  /** The line above the chart, as HTML: the running mean against its band, the share of
   * updates under the bound (in the window, and since the dashboard started). */
  function caption(summary, total, config, windowS, fmt) {
    const { window: size, band, bound } = config;
    if (!summary.count) {
      return "no innovations for this estimator yet: its filter publishes one at each range reading";
    }
    const parts = [];
    if (summary.mean !== null) {
      const ok = summary.mean >= band[0] && summary.mean <= band[1];
      parts.push(
        `mean NIS of the last ${size} updates <strong class="${ok ? "good" : "off"}" ` +
          `id="nis-mean">${summary.mean.toFixed(2)}</strong> (band ${band[0].toFixed(2)}–` +
          `${band[1].toFixed(2)})`,
      );
    }
    const share = summary.inside / summary.count;
    const cls = Math.abs(share - TARGET_INSIDE) <= INSIDE_TOLERANCE ? "good" : "off";
    parts.push(
      `<span class="${cls}" id="nis-inside">${fmt.percent(share)}</span> under ` +
        `${bound.toFixed(2)} over the last ${windowS} s (${summary.count.toLocaleString()})`,
    );
    if (total && total.count) {
      parts.push(
        `${fmt.percent(total.inside / total.count)} since the dashboard started ` +
          `(${total.count.toLocaleString()})`,
      );
    }
    parts.push(`target ${fmt.percent(TARGET_INSIDE, 0)}`);
    return parts.join(" · ");
  }

  const EXPLAIN =
    "No ground truth on the bus, so the filter is judged by its innovations: NIS = y²/S of " +
    "each range update. A consistent filter keeps about 95 % of the dots under the red line " +
    "and the mean (blue) inside the green band around 1; a mean above it means the filter " +
    "is overconfident (Q or R too small), below it too cautious (R too large).";

  return { create, caption, EXPLAIN };
})();
