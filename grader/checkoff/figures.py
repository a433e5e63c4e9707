"""The check-off's figures: the handout's Height Readings (the student's estimate with ±1σ
against the raw IR, the EMA and the reference: Written 2.3's figure), the NIS over time with its
band, and the flight with and without the IMU."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")  # files only, on any machine (a TA's laptop over ssh, CI)
import matplotlib.pyplot as plt
import numpy as np

from pidrone.grader.checkoff.consistency import BOUND_1, mean_band, nis_values
from pidrone.grader.checkoff.runs import FilterRun, Flight

RUNNING_MEAN = 50  # updates in the NIS's running mean


def _png(fig: plt.Figure) -> bytes:
    out = io.BytesIO()
    fig.savefig(out, format="png", dpi=110)
    plt.close(fig)
    return out.getvalue()


def _draw_height(ax: plt.Axes, student: FilterRun, flight: Flight, *others: FilterRun) -> None:
    t0 = flight.span_us[0]
    if flight.readings:
        readings = np.asarray(flight.readings, dtype=float)
        ax.plot(
            (readings[:, 0] - t0) / 1e6,
            readings[:, 1],
            ".",
            ms=2,
            color="0.6",
            label="IR range (raw)",
        )
    for run, colour in zip(others, ("tab:green", "tab:orange"), strict=False):
        if run.states:
            rows = np.asarray(run.states, dtype=float)
            ax.plot((rows[:, 0] - t0) / 1e6, rows[:, 1], lw=1, color=colour, label=run.name)
    if student.states:
        rows = np.asarray(student.states, dtype=float)
        t, mean = (rows[:, 0] - t0) / 1e6, rows[:, 1]
        sigma = np.sqrt(np.maximum(rows[:, 2], 0.0))
        ax.fill_between(
            t, mean - sigma, mean + sigma, color="tab:blue", alpha=0.25, label="yours ±1σ"
        )
        ax.plot(t, mean, lw=1.2, color="tab:blue", label=f"yours ({student.name})")
    ax.set_ylabel("height (m)")
    ax.legend(loc="upper right", fontsize=8)


def height_readings(
    student: FilterRun, reference: FilterRun, ema: FilterRun, flight: Flight
) -> bytes:
    fig, ax = plt.subplots(figsize=(9, 4))
    _draw_height(ax, student, flight, ema, reference)
    ax.set_title(f"Height readings: {flight.path.name}")
    ax.set_xlabel("time (s)")
    fig.tight_layout()
    return _png(fig)


def nis_over_time(student: FilterRun, reference: FilterRun, flight: Flight) -> bytes:
    fig, ax = plt.subplots(figsize=(11, 3.6))
    t0 = flight.span_us[0]
    for run, colour, size in ((reference, "tab:green", 1.5), (student, "tab:blue", 3)):
        if not run.innovations:
            continue
        u = [u for u, _, s in run.innovations if s > 0]
        nis = np.asarray(
            nis_values([y for _, y, _ in run.innovations], [s for *_, s in run.innovations])
        )
        t = (np.asarray(u, dtype=float) - t0) / 1e6
        ax.semilogy(
            t,
            np.maximum(nis, 1e-6),
            ".",
            ms=size,
            color=colour,
            alpha=0.5,
            label=f"{run.name}: y²/S",
        )
        if len(nis) >= RUNNING_MEAN:
            kernel = np.ones(RUNNING_MEAN) / RUNNING_MEAN
            ax.semilogy(
                t[RUNNING_MEAN - 1 :],
                np.convolve(nis, kernel, "valid"),
                color=colour,
                lw=1.5,
                label=f"{run.name}: running mean of {RUNNING_MEAN}",
            )
    low, high = mean_band(RUNNING_MEAN)
    ax.axhspan(low, high, color="tab:green", alpha=0.12, label=f"band of a mean of {RUNNING_MEAN}")
    ax.axhline(BOUND_1, color="tab:red", lw=1, ls="--", label="95 % bound of one value")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("NIS")
    ax.set_title("Normalised innovation squared: about 1 on average, 95 % under the red line")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    return _png(fig)


def with_and_without_imu(
    with_imu: FilterRun, flight: Flight, without_imu: FilterRun, flight_without: Flight
) -> bytes:
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharey=True)
    _draw_height(top, with_imu, flight)
    top.set_title(f"With the IMU: {flight.path.name}")
    _draw_height(bottom, without_imu, flight_without)
    bottom.set_title(f"Without the IMU: {flight_without.path.name} (range readings only)")
    bottom.set_xlabel("time (s)")
    fig.tight_layout()
    return _png(fig)
