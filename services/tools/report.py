"""The run summary as a table and a picture: shared by ``pidrone demo`` and ``pidrone replay``."""

from __future__ import annotations

import json
import tempfile
import threading
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from pidrone.services.analytics import RunCollector, Track

COVERAGE_TARGET = 0.68


def summary_table(summary: dict) -> Table:
    table = Table(title="Altitude against ground truth", title_justify="left")
    table.add_column("estimator")
    table.add_column("RMSE (mm)", justify="right")
    table.add_column("inside ±1σ", justify="right")
    table.add_column("estimates", justify="right")
    for name, row in summary["estimators"].items():
        rmse = "–" if row["rmse"] is None else f"{row['rmse'] * 1e3:.1f}"
        cov = row["coverage_1sigma"]
        cov_text = "–" if cov is None else f"{cov * 100:.1f} %"
        table.add_row(name, rmse, cov_text, str(row["count"]))
    return table


# The states of a 7-D summary ("states_7d", services/analytics7d.py) as the table shows them.
_STATES_7D = (
    ("x", "x", "mm", 1e3),
    ("y", "y", "mm", 1e3),
    ("z", "z", "mm", 1e3),
    ("x_dot", "ẋ", "mm/s", 1e3),
    ("y_dot", "ẏ", "mm/s", 1e3),
    ("z_dot", "ż", "mm/s", 1e3),
    ("yaw", "ψ", "°", 180 / np.pi),
)


def states_7d_table(states_7d: dict) -> Table:
    """Each 7-D estimator's RMSE and ±1σ coverage per state, and its NEES, as one table."""
    table = Table(title="7-D state against ground truth", title_justify="left")
    table.add_column("state")
    for name in states_7d:
        table.add_column(f"{name} RMSE", justify="right")
        table.add_column("inside ±1σ", justify="right")
    for key, label, unit, scale in _STATES_7D:
        cells = [f"{label} ({unit})"]
        for row in states_7d.values():
            rmse, cov = row["rmse"][key], row["coverage_1sigma"][key]
            cells.append("–" if rmse is None else f"{rmse * scale:.1f}")
            cells.append("–" if cov is None else f"{cov * 100:.1f} %")
        table.add_row(*cells)
    table.add_section()
    band = next(iter(states_7d.values()))["nees"]["band_95"]
    # a consistent filter: 68 % inside ±1σ; NEES mean 7, with 95 % of steps in its band
    cells = [f"NEES: mean; in [{band[0]:.2f}, {band[1]:.2f}]"]
    for row in states_7d.values():
        nees = row["nees"]
        cells.append("–" if nees["mean"] is None else f"{nees['mean']:.2f}")
        cells.append("–" if nees["inside_band"] is None else f"{nees['inside_band'] * 100:.1f} %")
    table.add_row(*cells)
    return table


def rates_table(summary: dict) -> Table:
    table = Table(title="Message rates", title_justify="left")
    table.add_column("key")
    table.add_column("Hz", justify="right")
    for key, hz in summary["rates_hz"].items():
        table.add_row(key, f"{hz:.1f}")
    return table


def print_summary(summary: dict, console: Console | None = None) -> None:
    console = console or Console()
    console.print(summary_table(summary))
    if summary.get("states_7d"):
        console.print(states_7d_table(summary["states_7d"]))
    if summary["rates_hz"]:
        console.print(rates_table(summary))


def write_summary(summary: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2) + "\n")


def _seconds(track: Track, t0: int) -> np.ndarray:
    return (np.asarray(track.utime, dtype=float) - t0) / 1e6


def plot_run(collector: RunCollector, path: Path, primary: str = "ukf2d", title: str = "") -> Path:
    """Height Readings (top) and UKF Analysis (bottom), as the handout's two views, to PNG."""
    # matplotlib is a third of a second to import: only for a plot asked for (replay --plot)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tracks = [t for t in [collector.ir_raw, *collector.estimators.values()] if t.utime]
    t0 = min((t.utime[0] for t in tracks), default=0)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(11, 7), sharex=True, height_ratios=[3, 2])
    # Fixed margins that fit these labels: tight_layout would draw the figure twice.
    fig.subplots_adjust(left=0.07, right=0.985, top=0.955, bottom=0.075, hspace=0.14)
    if collector.ir_raw.utime:
        top.plot(
            _seconds(collector.ir_raw, t0),
            collector.ir_raw.z,
            ".",
            ms=2,
            color="tab:orange",
            alpha=0.5,
            label="raw IR",
        )
    if collector.truth.utimes:
        truth_t = (np.asarray(collector.truth.utimes, dtype=float) - t0) / 1e6
        top.plot(truth_t, collector.truth.z, color="black", lw=1.2, label="ground truth")
    ema = collector.estimators.get("ema")
    if ema and ema.utime:
        top.plot(_seconds(ema, t0), ema.z, color="tab:pink", lw=1, label="EMA")
    main = collector.estimators.get(primary)
    if main and main.utime:
        t = _seconds(main, t0)
        z = np.asarray(main.z)
        sigma = np.sqrt(np.clip(np.asarray(main.var), 0.0, None))  # a wrong filter: var < 0
        top.plot(t, z, color="tab:blue", lw=1, label=primary)
        top.fill_between(
            t, z - sigma, z + sigma, color="tab:blue", alpha=0.25, lw=0, label=f"{primary} ±1σ"
        )
        truth_z = np.array([collector.truth.at(u) for u in main.utime], dtype=float)
        ok = np.isfinite(truth_z)
        err = z[ok] - truth_z[ok]
        bottom.fill_between(
            t[ok], -sigma[ok], sigma[ok], color="tab:blue", alpha=0.25, lw=0, label="±1σ"
        )
        bottom.plot(t[ok], err, color="tab:orange", lw=0.8, label="error vs truth")
        inside = float(np.mean(np.abs(err) <= sigma[ok])) if err.size else float("nan")
        bottom.set_title(
            f"UKF Analysis: {inside * 100:.1f} % of errors inside ±1σ "
            f"(target ~{COVERAGE_TARGET * 100:.0f} %)",
            fontsize=10,
            loc="left",
        )
    top.set_ylabel("altitude (m)")
    top.set_title(title or "Height Readings", fontsize=11, loc="left")
    top.legend(loc="upper right", fontsize=8, ncols=3)
    bottom.set_ylabel("error (m)")
    bottom.set_xlabel("time (s)")
    bottom.legend(loc="upper right", fontsize=8)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    # zlib level 1: a tenth of the encoding time of the default, for a file about 1.3x larger
    fig.savefig(path, dpi=110, pil_kwargs={"compress_level": 1})
    plt.close(fig)
    return path


# pyplot keeps global state (the current figure, the figure manager): threads draw one at a time.
_PLOT_LOCK = threading.Lock()


def render_png(collector: RunCollector, primary: str, title: str) -> bytes:
    """:func:`plot_run` as PNG bytes (what a process drawing for the grader sends back)."""
    with tempfile.TemporaryDirectory() as scratch, _PLOT_LOCK:
        return plot_run(collector, Path(scratch) / "plot.png", primary, title).read_bytes()
