"""End to end in headless Chromium: ``pidrone up --others simulator --dashboard`` (simulator,
ukf2d, EMA, analytics and the dashboard as processes) for one drone, a second simulated drone
beside it, and the page in a browser: both views draw the live stream, the selector switches
drones, and stopping a simulator shows "no data"; a planar flight with the 7-D UKF draws the
top view. Screenshots go to ``out/test-artifacts/dashboard/``; with
``PIDRONE_UPDATE_DOC_SCREENSHOTS=1`` the first one and the top view also replace
``course_docs/img/dashboard-live.png`` and ``dashboard-top-view.png``."""

from __future__ import annotations

import itertools
import math
import os
import shutil
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Page, sync_playwright

from pidrone.services.student import DEFAULT_STUDENT_FILE
from tests.dashboard.support import ARTIFACTS, REPO, Dashboard, start_dashboard
from tests.support.ports import free_port
from tests.support.processes import CLI, Processes

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
DOC_SCREENSHOT = REPO / "course_docs" / "img" / "dashboard-live.png"
DOC_TOP_VIEW = REPO / "course_docs" / "img" / "dashboard-top-view.png"
SOLUTION = REPO / "solutions" / DEFAULT_STUDENT_FILE  # the reference solution, as a student's

pytestmark = [
    pytest.mark.zenoh,
    pytest.mark.slow,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin"),
]

# Pixels of a chart's plot area (not its axes) close to each series' colour:
# [r, g, b, lowest alpha, highest alpha].
COLOUR_COUNTS = """
([chartName, targets]) => {
  const chart = window.__dashboardCharts[chartName];
  const { left, top, width, height } = chart.bbox;
  const pixels = chart.ctx.getImageData(left, top, width, height).data;
  const counts = Object.fromEntries(Object.keys(targets).map((name) => [name, 0]));
  for (let i = 0; i < pixels.length; i += 4) {
    for (const [name, [r, g, b, a0, a1]] of Object.entries(targets)) {
      const a = pixels[i + 3];
      const near =
        Math.abs(pixels[i] - r) + Math.abs(pixels[i + 1] - g) + Math.abs(pixels[i + 2] - b);
      if (a >= a0 && a <= a1 && near <= 90) counts[name]++;
    }
  }
  return counts;
}
"""
HEIGHT_COLOURS = {
    "range": [255, 127, 14, 200, 255],
    "ukf": [31, 119, 180, 200, 255],
    "ema": [227, 119, 194, 200, 255],
    "truth": [0, 0, 0, 200, 255],
}
ANALYSIS_COLOURS = {"error": [255, 127, 14, 200, 255], "band": [31, 119, 180, 20, 140]}


@pytest.fixture
def browser_page() -> Iterator[Page]:
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield browser.new_page(viewport={"width": 1280, "height": 1150})
        finally:
            browser.close()


def shoot(page: Page, name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / name
    page.screenshot(path=str(path), full_page=True)
    return path


def test_the_page_draws_both_views_switches_drones_and_shows_silence(
    procs: Processes, browser_page: Page
) -> None:
    page = browser_page
    http_port = free_port()
    tag = uuid.uuid4().hex[:4]
    drone, other = f"alpha-{tag}", f"bravo-{tag}"
    # The second drone's simulator first: it holds the rendezvous when the launcher's five
    # processes start, so none of them waits out Zenoh's back-off on a refused connect.
    second = procs.start(
        [*CLI, "run", "simulator", "--drone", other, "--profile", "step", "--seed", "2"],
        "simulator-b",
    )
    second.wait_running()
    up = procs.cli(
        "up",
        "--others",
        "simulator",
        "--dashboard",
        "--dashboard-port",
        str(http_port),
        "--no-browser",
        "--drone",
        drone,
        name="up",
    )
    up.wait_for_stderr(f"dashboard: http://127.0.0.1:{http_port}/", timeout=30.0)
    dashboard = Dashboard(up, http_port)
    try:
        dashboard.wait_health(
            lambda h: (
                f"pidrone/{drone}/analysis/ukf2d" in h["keys"]
                and f"pidrone/{other}/sensor/range" in h["keys"]
            ),
            timeout=30.0,
        )
    finally:
        dashboard.close()

    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(dashboard.url)
    # The dashboard runs with the launcher's --drone: that drone is shown first.
    page.wait_for_function(
        """drone => {
          const d = window.__dashboard;
          return d.drone === drone && d.ukf === "ukf2d" && d.points.range > 80 &&
            d.points.truth > 100 && d.points.ukf > 100 && d.points.ema > 80 && d.points.error > 100;
        }""",
        arg=drone,
        timeout=30_000,
    )
    # The band widens as the flight goes on: on a loaded machine the first renders after those
    # counts may still be short of it, so the pixels are read again until they are there.
    deadline = time.monotonic() + 15.0
    while True:
        page.wait_for_timeout(300)  # the next render has drawn them
        height = page.evaluate(COLOUR_COUNTS, ["height", HEIGHT_COLOURS])
        analysis = page.evaluate(COLOUR_COUNTS, ["analysis", ANALYSIS_COLOURS])
        drawn = min(height.values()) > 50 and analysis["error"] > 100 and analysis["band"] > 2000
        if drawn or time.monotonic() > deadline:
            break
    shot = shoot(page, "dashboard-live.png")
    assert page.evaluate("() => window.__dashboard.view") == "analysis", "truth is on the bus"
    assert page.locator("#nis-chart").is_hidden()
    assert page.locator("#top-view").is_hidden(), "no 7-D state: no top view"
    assert min(height.values()) > 50, height
    assert analysis["error"] > 100 and analysis["band"] > 2000, analysis
    coverage = page.locator("#coverage-window").inner_text()
    assert coverage.endswith("%") and 0 < float(coverage.rstrip(" %")) <= 100
    assert page.locator("#keys tr[data-key]").count() == 8  # with innovation/ukf2d
    # The rates panel's lost column: each key's messages missing by header.seq, a number.
    assert page.locator("#keys thead th").nth(3).inner_text() == "lost"
    for lost in page.locator("#keys tr[data-key]").evaluate_all(
        "rows => rows.map((row) => [row.dataset.lost, row.cells[3].textContent])"
    ):
        assert lost[0].isdigit() and lost[1].replace(",", "").isdigit(), lost
    assert shot.stat().st_size > 10_000
    if os.environ.get("PIDRONE_UPDATE_DOC_SCREENSHOTS") == "1":
        # 25 s of flight fill most of the 30 s window: the handout's picture.
        page.wait_for_function("() => window.__dashboard.points.error > 2000", timeout=60_000)
        page.wait_for_timeout(300)
        shutil.copyfile(shoot(page, "dashboard-doc.png"), DOC_SCREENSHOT)

    check_window_zoom_and_pause(page)

    page.select_option("#drone", other)
    page.wait_for_function(
        """other => {
          const d = window.__dashboard;
          return d.drone === other && d.points.range > 80 && d.points.truth > 100 &&
            d.points.ukf === 0 && d.ukf === null;
        }""",
        arg=other,
        timeout=15_000,
    )
    assert f"drone={other}" in page.url
    shoot(page, "dashboard-switched.png")

    check_two_publishers_warn(procs, page, other)

    second.stop()
    page.wait_for_function(
        "key => window.__dashboard.stale.includes(key)",
        arg=f"pidrone/{other}/sensor/range",
        timeout=15_000,
    )
    banner = page.locator("#height-stale")
    assert banner.is_visible() and "sensor/range: no data for" in banner.inner_text()
    row = page.locator(f'#keys tr[data-key="pidrone/{other}/sensor/range"]')
    assert "stale" in row.get_attribute("class") and "no data for" in row.inner_text()
    shoot(page, "dashboard-no-data.png")
    assert not errors, errors

    up.stop(timeout=10.0)
    assert "dashboard stopped" in up.stderr()


def check_two_publishers_warn(procs: Processes, page: Page, drone: str) -> None:
    """A second publisher on the shown drone's range (the simulator's, and a driver's, as
    ``pidrone pub`` stands in for it): the Messages panel says so above its table and tags the
    key's row."""
    key = f"pidrone/{drone}/sensor/range"
    second = procs.cli(
        *("pub", "sensor/range", "range_t", "range=0.42", "max_range=3.0"),
        *("--rate", "30", "--drone", drone),
        name="pub-range",
    )
    banner = page.locator("#keys-warning")
    banner.wait_for(state="visible", timeout=15_000)
    assert f"{key} has 2 publishers at once" in banner.inner_text()
    row = page.locator(f'#keys tr[data-key="{key}"]')
    assert "shared" in row.get_attribute("class") and row.get_attribute("data-publishers") == "2"
    assert "2 publishers" in row.locator("td").first.inner_text()
    others = page.locator("#keys tr[data-key].shared")
    assert others.count() == 1, "the drone's other keys have one publisher each"
    shoot(page, "dashboard-two-publishers.png")
    second.stop()


X_RANGE = """name => {
  const x = window.__dashboardCharts[name].scales.x;
  return [x.min, x.max];
}"""


def check_window_zoom_and_pause(page: Page) -> None:
    """The 5 s window, a drag-zoom that both charts follow and that freezes them, Live to
    return, and Pause that holds the view while frames keep coming."""
    page.click('#windows button[data-window="5"]')
    page.wait_for_function(
        f"() => {{ const [a, b] = ({X_RANGE})('height'); return Math.abs(b - a - 5) < 1e-6; }}"
    )
    over = page.locator("#height-chart .u-over").bounding_box()
    middle = over["y"] + over["height"] / 2
    page.mouse.move(over["x"] + over["width"] * 0.3, middle)
    page.mouse.down()
    page.mouse.move(over["x"] + over["width"] * 0.6, middle, steps=5)
    page.mouse.up()
    page.wait_for_function("() => window.__dashboard.zoomed")
    zoomed = page.evaluate(X_RANGE, "height")
    assert 1.0 < zoomed[1] - zoomed[0] < 2.0, zoomed  # 30 % of the 5 s window
    assert page.evaluate(X_RANGE, "analysis") == pytest.approx(zoomed)
    frames = page.evaluate("() => window.__dashboard.frames")
    page.wait_for_function(f"() => window.__dashboard.frames > {frames + 5}")
    assert page.evaluate(X_RANGE, "height") == zoomed, "a zoomed view holds still"

    page.click("#live")
    page.wait_for_function(
        f"() => {{ const [a, b] = ({X_RANGE})('height'); return b - a > 4.99 && b > {zoomed[1]}; }}"
    )
    page.click("#pause")
    assert page.locator("#pause").inner_text() == "Resume"
    held = page.evaluate(X_RANGE, "height")
    frames = page.evaluate("() => window.__dashboard.frames")
    page.wait_for_function(f"() => window.__dashboard.frames > {frames + 5}")
    assert page.evaluate(X_RANGE, "height") == held, "a paused view holds still"
    page.click("#pause")
    page.wait_for_function(f"() => ({X_RANGE})('height')[1] > {held[1]}")
    page.click('#windows button[data-window="30"]')


COMPANION_COLOURS = {**HEIGHT_COLOURS, "companion": [44, 160, 44, 200, 255]}
# Height Readings' UKF line, shown or hidden.
SHOW_UKF_LINE = """
(show) => {
  const chart = window.__dashboardCharts.height;
  // the line itself, labelled "UKF" ("UKF +1σ" and "UKF −1σ" are its band's edges)
  const index = chart.series.findIndex((s) => s.label === "UKF");
  if (index < 0) throw new Error("no UKF line in Height Readings");
  chart.setSeries(index, { show });
}
"""
NIS_COLOURS = {
    "nis": [255, 127, 14, 150, 255],
    "mean": [31, 119, 180, 200, 255],
    "bound": [214, 39, 40, 200, 255],
    "band": [44, 160, 44, 20, 140],
}


def test_a_flight_without_truth_shows_nis_and_both_filters(
    procs: Processes, browser_page: Page, tmp_path: Path
) -> None:
    """A drone-like run: the student's filter (the reference solution) beside ukf2d and the EMA
    in ``pidrone up``, no simulator: a flight's sensor readings played onto the drone, so no
    truth and no analysis is on the bus. UKF Analysis shows NIS with its 95 % line and the mean
    with its band; Height Readings draws the student's estimate and the reference's."""
    page = browser_page
    http_port = free_port()
    drone = f"pi-{uuid.uuid4().hex[:4]}"
    flight = tmp_path / "flight.lcmlog"
    simulate = procs.cli(
        *("simulate", "--profile", "up-down", "--duration", "40", "--seed", "4"),
        *("--out", str(flight)),
        name="simulate",
    )
    assert simulate.wait_exit(60.0) == 0, simulate.describe()
    up = procs.cli(
        *("up", "--student", str(SOLUTION), "--others", "ukf2d", "ema", "--dashboard"),
        *("--dashboard-port", str(http_port), "--no-browser", "--drone", drone),
        name="up",
    )
    up.wait_for_stderr(f"dashboard: http://127.0.0.1:{http_port}/", timeout=30.0)
    procs.cli(
        *("play", str(flight), "--drone", drone, "--keys", "sensor/range", "sensor/imu"),
        name="play",
    )
    dashboard = Dashboard(up, http_port)
    try:
        health = dashboard.wait_health(
            lambda h: (
                h["keys"].get(f"pidrone/{drone}/innovation/ukf2d_student", {}).get("count", 0) > 50
                and f"pidrone/{drone}/innovation/ukf2d" in h["keys"]
            ),
            timeout=60.0,
        )
    finally:
        dashboard.close()
    assert not any("/analysis/" in key or "/truth/" in key for key in health["keys"])

    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"{dashboard.url}?drone={drone}")
    page.click('#windows button[data-window="5"]')  # the flight has just begun: 5 s of it
    page.wait_for_function(
        """() => {
          const d = window.__dashboard;
          return d.view === "nis" && d.ukf === "ukf2d_student" && d.companion === "ukf2d" &&
            d.points.nis > 250 && d.points.ukf > 250 && d.points.companion > 250;
        }""",
        timeout=30_000,
    )
    assert page.locator("body").get_attribute("data-view") == "nis"
    assert page.locator("#analysis-chart").is_hidden() and page.locator("#nis-chart").is_visible()
    deadline = time.monotonic() + 15.0
    while True:
        page.wait_for_timeout(300)
        height = page.evaluate(COLOUR_COUNTS, ["height", COMPANION_COLOURS])
        # The student's filter is the reference solution: its line covers the companion's
        # exactly, so the companion is counted with the UKF's line hidden a moment.
        # Once the redraw has taken the UKF's line off (a loaded machine's page redraws late).
        page.evaluate(SHOW_UKF_LINE, False)
        for _ in range(20):
            page.wait_for_timeout(100)
            hidden = page.evaluate(COLOUR_COUNTS, ["height", COMPANION_COLOURS])
            if hidden["ukf"] < 10:
                break
        height["companion"] = hidden["companion"]
        page.evaluate(SHOW_UKF_LINE, True)
        nis = page.evaluate(COLOUR_COUNTS, ["nis", NIS_COLOURS])
        drawn = height["ukf"] > 50 and height["companion"] > 50 and min(nis.values()) > 50
        if drawn or time.monotonic() > deadline:
            break
    shoot(page, "dashboard-nis.png")
    assert height["ukf"] > 50 and height["companion"] > 50, height
    assert height["truth"] < 10, "no truth on the bus"
    assert min(nis.values()) > 50, nis
    assert "innovations (no ground truth" in page.locator("#analysis-title").inner_text()
    caption = page.locator("#coverage").inner_text()
    assert "mean NIS of the last 50 updates" in caption and "under 3.84" in caption, caption
    mean = float(page.locator("#nis-mean").inner_text())
    assert 0.1 < mean < 10, "the reference solution's NIS is near 1"
    assert "consistent filter" in page.locator("#nis-explain").inner_text()
    legend = page.locator("#height-chart .u-legend").inner_text()
    assert "UKF: ukf2d_student" in legend and "ukf2d" in legend, legend

    page.select_option("#ukf", "ukf2d")  # the reference in blue, the student's beside it
    page.wait_for_function(
        """() => window.__dashboard.ukf === "ukf2d" &&
             window.__dashboard.companion === "ukf2d_student" """
    )
    assert "ukf2d_student" in page.locator("#height-chart .u-legend").inner_text()
    assert not errors, errors
    up.stop(timeout=10.0)


# The top view as drawn, with what it was drawn from: the scale on its <svg>, the newest rows
# of the estimate and the truth, and the ukf7d's ellipse, arrow, paths, dots and ticks.
TOP_VIEW = """
() => {
  const svg = document.querySelector("#top-chart svg.top-svg");
  const group = svg.querySelector('.top-estimator[data-estimator="ukf7d"]');
  const num = (node, name) => Number(node.getAttribute(name));
  const ellipse = group.querySelector(".top-ellipse");
  const arrow = group.querySelector(".top-heading line");
  const ticks = (cls, attr) => Array.from(svg.querySelectorAll(cls)).map(
    (tick) => [Number(tick.dataset.value), num(tick, attr)]);
  const closeup = document.querySelector("#top-closeup svg .top-ellipse");
  return {
    scale: Object.fromEntries(Object.entries(svg.dataset).map(([k, v]) => [k, Number(v)])),
    drawn: window.__dashboard.top.drawn,
    ellipse: ["cx", "cy", "rx", "ry"].map((name) => num(ellipse, name)),
    rotation: ellipse.getAttribute("transform"),
    arrow: ["x1", "y1", "x2", "y2"].map((name) => num(arrow, name)),
    path: group.querySelector(".top-path").getAttribute("points").split(" ").length,
    truthPath: svg.querySelector(".top-truth .top-path").getAttribute("points").split(" ").length,
    dots: svg.querySelectorAll(".top-camera circle").length,
    xTicks: ticks(".top-tick-x", "x"),
    yTicks: ticks(".top-tick-y", "y"),
    labels: Array.from(svg.querySelectorAll(".top-axis-label")).map((n) => n.textContent),
    closeupRx: closeup ? num(closeup, "rx") : 0,
  };
}
"""


def test_the_top_view_draws_a_planar_flight_from_above(
    procs: Processes, browser_page: Page
) -> None:
    """The square flown live (the simulator and ukf7d as processes) beside a dashboard: the top
    view shows, drawn to one scale on both axes in metres, the estimate's path, its ±1σ
    ellipse and its yaw arrow where the newest rows put them, the truth and the camera's
    poses."""
    page = browser_page
    drone = f"square-{uuid.uuid4().hex[:4]}"
    proc, http_port = start_dashboard(procs)  # first: the others join its rendezvous at once
    simulator = ["run", "simulator", "--drone", drone, "--profile", "square", "--seed", "3"]
    procs.start([*CLI, *simulator], "simulator")
    procs.start([*CLI, "run", "ukf7d", "--drone", drone], "ukf7d")
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"http://127.0.0.1:{http_port}/?drone={drone}")
    # 2 s at rest at the origin, then along x: 30 rows of each (3 s at 10 Hz) and under way
    page.wait_for_function(
        """() => {
          const drawn = window.__dashboard.top.drawn;
          const ukf = drawn && drawn.estimators.ukf7d;
          return ukf && ukf.points >= 30 && drawn.truth && drawn.truth.points >= 30 &&
            drawn.truth.x > 0.2 && drawn.camera >= 10;
        }""",
        timeout=30_000,
    )
    page.click("#pause")  # the drawing holds still while it is read
    top = page.evaluate(TOP_VIEW)
    shot = ARTIFACTS / "dashboard-top-view.png"
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.locator("#top-view").screenshot(path=str(shot))
    assert page.locator("#top-view").is_visible()

    scale, ukf, truth = top["scale"], top["drawn"]["estimators"]["ukf7d"], top["drawn"]["truth"]
    s = scale["pxPerM"]
    px = scale["left"] + (ukf["x"] - scale["xMin"]) * s
    py = scale["top"] + (scale["yMax"] - ukf["y"]) * s
    assert -0.2 < ukf["x"] < 1.2 and -0.2 < ukf["y"] < 1.2, ukf  # on the 1 m square
    assert math.hypot(ukf["x"] - truth["x"], ukf["y"] - truth["y"]) < 0.2, (ukf, truth)
    assert 0 < ukf["minor"] <= ukf["major"] < 0.2, ukf
    cx, cy, rx, ry = top["ellipse"]
    assert (cx, cy) == (pytest.approx(px, abs=0.06), pytest.approx(py, abs=0.06))
    assert (rx, ry) == (
        pytest.approx(ukf["major"] * s, abs=0.01),
        pytest.approx(ukf["minor"] * s, abs=0.01),
    )
    degrees = float(top["rotation"].removeprefix("rotate(").split()[0])
    assert degrees == pytest.approx(-math.degrees(ukf["angle"]), abs=0.01), "y is down on screen"
    x1, y1, x2, y2 = top["arrow"]
    assert (x1, y1) == (pytest.approx(cx), pytest.approx(cy))
    heading = math.atan2(-(y2 - y1), x2 - x1)  # the screen's y down, the world's up
    assert abs(math.remainder(heading - ukf["yaw"], math.tau)) < 0.01, (heading, ukf["yaw"])
    assert top["path"] == ukf["points"] and top["truthPath"] == truth["points"]
    assert top["dots"] == top["drawn"]["camera"]
    # one metre as long on both axes: the ticks are pxPerM apart per metre, down for y
    for ticks, sign in ((top["xTicks"], 1), (top["yTicks"], -1)):
        assert len(ticks) >= 3, ticks
        for (v0, p0), (v1, p1) in itertools.pairwise(ticks):
            assert sign * (p1 - p0) / (v1 - v0) == pytest.approx(s, rel=0.005)
    assert top["labels"] == ["x (m)", "y (m)"]
    assert top["closeupRx"] > 10, "the close-up shows the ellipse to its own scale"
    legend = page.locator("#top-legend").inner_text()
    for text in ("ukf7d", "ground truth", "camera poses", "from the truth"):
        assert text in legend, legend
    assert shot.stat().st_size > 10_000
    assert not errors, errors
    if os.environ.get("PIDRONE_UPDATE_DOC_SCREENSHOTS") == "1":
        page.click("#pause")  # live again, for a whole lap of the square: 2 s at rest and 16 s
        page.wait_for_function(
            "() => window.__dashboard.top.drawn.truth.points > 200", timeout=60_000
        )
        page.wait_for_timeout(300)
        page.locator("#top-view").screenshot(path=str(DOC_TOP_VIEW))
    proc.stop()
