"""``ir_sample_variance_calculation.py -l`` draws the line chart to a file of its own:
``ir_histogram.png`` is the figure ``ukf2d_written_solutions.tex`` includes, and stays the
histogram."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from pidrone.services.tools import classroom

TOOL = classroom.REPO_ROOT / "stencil" / "ir_sample_variance_calculation.py"


def run_tool(cwd: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MPLBACKEND")}
    return subprocess.run(
        [sys.executable, str(TOOL), *argv],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_line_chart_never_replaces_the_histogram(tmp_path: Path) -> None:
    readings = np.random.default_rng(5).normal(0.3, 0.02, 300)
    (tmp_path / "ir_data.txt").write_text("\n".join(f"{r:.6f}" for r in readings) + "\n")
    histogram = run_tool(tmp_path)  # no display: saved under its default name
    assert histogram.returncode == 0, histogram.stderr
    assert "plot saved to ir_histogram.png" in histogram.stdout
    drawn = (tmp_path / "ir_histogram.png").read_bytes()

    line = run_tool(tmp_path, "-l")
    assert line.returncode == 0, line.stderr
    assert "plot saved to ir_line_chart.png" in line.stdout
    assert (tmp_path / "ir_line_chart.png").stat().st_size > 5_000
    assert (tmp_path / "ir_histogram.png").read_bytes() == drawn

    refused = run_tool(tmp_path, "-l", "--save", "ir_histogram.png")
    assert refused.returncode == 2
    assert "the histogram your ukf2d_written_solutions.tex includes" in refused.stderr
    assert (tmp_path / "ir_histogram.png").read_bytes() == drawn
