"""``pidrone demo``: the whole service set, live, then a summary on disk."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tests.support.processes import Processes, bad_log_lines
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh

DURATION_S = 5.0


def test_demo_writes_summary_and_plot(procs: Processes, tmp_path: Path, drone: str) -> None:
    """With $PIDRONE_RENDEZVOUS and $PIDRONE_DRONE set, ``pidrone demo --duration 5`` exits 0
    and writes summary.json in the documented schema (ukf2d tracking truth within a few cm,
    with a ±1σ coverage; ema and raw IR without one; sensor rates near 57 and 26 Hz) and a PNG
    plot; its services logged no errors."""
    out = tmp_path / "demo"
    demo = procs.cli("demo", "--duration", str(DURATION_S), "--out", str(out), name="demo")
    demo.finish(timeout=60.0)

    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"estimators", "rates_hz"}
    estimators = summary["estimators"]
    assert {"ukf2d", "ema", "ir_raw"} <= set(estimators), estimators
    for name in ("ukf2d", "ema", "ir_raw"):
        row = estimators[name]
        assert set(row) == {"rmse", "coverage_1sigma", "count"}, row
        assert isinstance(row["count"], int) and row["count"] > 20 * DURATION_S, (name, row)
        assert isinstance(row["rmse"], float) and math.isfinite(row["rmse"]), (name, row)
    assert estimators["ukf2d"]["rmse"] < 0.03
    assert estimators["ukf2d"]["rmse"] < estimators["ir_raw"]["rmse"]
    coverage = estimators["ukf2d"]["coverage_1sigma"]
    assert isinstance(coverage, float) and 0.3 < coverage <= 1.0, coverage
    assert estimators["ema"]["coverage_1sigma"] is None
    assert estimators["ir_raw"]["coverage_1sigma"] is None

    rates = summary["rates_hz"]
    assert all(isinstance(hz, float) for hz in rates.values()), rates
    assert 40.0 < rates[f"pidrone/{drone}/sensor/range"] < 75.0, rates
    assert 18.0 < rates[f"pidrone/{drone}/sensor/imu"] < 35.0, rates
    assert rates[f"pidrone/{drone}/state/ukf2d"] > 60.0, rates

    png = (out / "demo.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000
    assert (out / "run.lcmlog").stat().st_size > 0
    logs = sorted((out / "logs").glob("*.log"))
    assert {p.stem for p in logs} == {"ukf2d", "ema", "analytics", "simulator"}
    for path in logs:
        assert not bad_log_lines(path.read_text()), path.read_text()
    assert wait_until(lambda: not demo.alive(), 1.0)
