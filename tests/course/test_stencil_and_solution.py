"""The stencil runs before it is finished; the solution equals the reference UKF (the 2-D part's
and the 7-D part's)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pidrone.interfaces import ReplayNode, decode, state_t
from pidrone.interfaces.frames import wrap_angle
from pidrone.interfaces.keys import ESTIMATOR_7D, STUDENT_ESTIMATOR, STUDENT_ESTIMATOR_7D
from pidrone.interfaces.states import STATE_7D, YAW
from pidrone.services import analytics7d, simulator
from pidrone.services.ema import EmaConfig
from pidrone.services.student import (
    CLASS_NAME_7D,
    CLASS_NAMES,
    DEFAULT_STUDENT_FILE,
    STUDENT_FILE_7D,
    load_student_module,
)
from pidrone.services.tools import classroom
from pidrone.services.tools.scenario import EstimatorConfigs, replay_events, simulated_events
from pidrone.services.ukf2d import Ukf2dConfig

ROOT = classroom.REPO_ROOT
REFERENCE_CONFIGS = EstimatorConfigs(
    ukf2d=Ukf2dConfig(ir_var=5e-4, accel_var=0.05, ir_throttled=False, imu_throttled=False),
    ema=EmaConfig(alpha=0.2),
)


def replay_cli(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", "replay", *argv],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture(scope="module")
def scenario_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("scenario") / "s.lcmlog"
    made = subprocess.run(
        [
            sys.executable,
            "-m",
            "pidrone.services.tools.cli",
            "simulate",
            "--duration",
            "5",
            "--out",
            str(log),
        ],
        capture_output=True,
        text=True,
    )
    assert made.returncode == 0, made.stderr
    return log


def test_bare_stencil_stops_politely_at_the_first_todo(scenario_log: Path) -> None:
    result = replay_cli(
        str(scenario_log), "--student", str(ROOT / "stencil" / DEFAULT_STUDENT_FILE)
    )
    assert result.returncode == 3
    assert "unfinished TODO: TODO 1.3.3" in result.stderr
    assert f"{DEFAULT_STUDENT_FILE.name}:" in result.stderr
    assert "Traceback" not in result.stderr


def test_bare_7d_stencil_stops_politely_at_its_first_todo(scenario_log: Path) -> None:
    """The 7-D stencil is found by its class and stops at its R, as the 2-D one does (any log
    does: it stops before its first message)."""
    result = replay_cli(str(scenario_log), "--student", str(ROOT / "stencil" / STUDENT_FILE_7D))
    assert result.returncode == 3
    assert "unfinished TODO: TODO 1.3.6" in result.stderr
    assert f"{STUDENT_FILE_7D.name}:" in result.stderr
    assert "Traceback" not in result.stderr


def test_stencil_with_r_filled_stops_at_the_next_todo(scenario_log: Path, tmp_path: Path) -> None:
    student = tmp_path / "student.py"
    text = (ROOT / "stencil" / DEFAULT_STUDENT_FILE).read_text()
    text = text.replace(
        'raise NotImplementedError("TODO 1.3.3: set self.ukf.R")',
        "self.ukf.R = np.array([[0.0005]])",
    )
    student.write_text(text)
    result = replay_cli(str(scenario_log), "--student", str(student))
    assert result.returncode == 3
    assert "TODO: initialize in ir_data_callback" in result.stderr
    assert "Traceback" not in result.stderr


def test_solution_equals_the_reference_ukf_within_1e_9() -> None:
    events = simulated_events(simulator.SimConfig("up-down", 30.0, seed=2), "course")
    module = load_student_module(ROOT / "solutions" / DEFAULT_STUDENT_FILE)
    assert module.ESTIMATOR_NAME == STUDENT_ESTIMATOR  # where the tools look for it
    node = ReplayNode(events)
    module.UKFStateEstimator2D(node, loop_hz=30.0).start_loop()
    mine = [decode(o.payload, state_t) for o in node.outputs]
    reference, _ = replay_events(events, ["ukf2d"], REFERENCE_CONFIGS)
    theirs = [
        decode(o.payload, state_t) for o in reference.outputs_on(reference.keys.state("ukf2d"))
    ]
    assert len(mine) == len(theirs) > 2000
    for a, b in zip(mine, theirs, strict=True):
        assert a.header.utime == b.header.utime
        np.testing.assert_allclose(a.mean, b.mean, atol=1e-9, rtol=0)
        np.testing.assert_allclose(a.covariance, b.covariance, atol=1e-9, rtol=0)


def test_solution_runs_through_the_replay_command(scenario_log: Path, tmp_path: Path) -> None:
    summary = tmp_path / "s.json"
    result = replay_cli(
        str(scenario_log),
        "--student",
        str(ROOT / "solutions" / DEFAULT_STUDENT_FILE),
        "--summary",
        str(summary),
    )
    assert result.returncode == 0, result.stderr
    assert f'"{STUDENT_ESTIMATOR}"' in summary.read_text()


def test_7d_solution_agrees_with_the_reference_ukf7d_on_a_square() -> None:
    """30 s of the square: the 7-D solution's estimates are ukf7d's, time for time, to 1e-9
    (the yaw on the circle), and so are its scores against the truth: ±1σ coverage near 68 %
    on every state."""
    events = simulated_events(simulator.SimConfig("square", 30.0, seed=3), "course")
    module = load_student_module(ROOT / "solutions" / STUDENT_FILE_7D, CLASS_NAMES)
    assert module.ESTIMATOR_NAME == STUDENT_ESTIMATOR_7D
    node = ReplayNode(events)
    getattr(module, CLASS_NAME_7D)(node, loop_hz=30.0).start_loop()
    mine = [decode(o.payload, state_t) for o in node.outputs]
    reference, _ = replay_events(events, [ESTIMATOR_7D], EstimatorConfigs())
    key = reference.keys.state(ESTIMATOR_7D)
    theirs = [decode(o.payload, state_t) for o in reference.outputs_on(key)]
    assert len(mine) == len(theirs) > 3000
    assert all(m.n == 7 and m.estimator == STUDENT_ESTIMATOR_7D for m in mine)
    assert [m.header.utime for m in mine] == [t.header.utime for t in theirs]
    diff = np.array([m.mean for m in mine]) - np.array([t.mean for t in theirs])
    diff[:, YAW] = [wrap_angle(d) for d in diff[:, YAW]]
    assert np.abs(diff).max() < 1e-9
    covariances = np.array([m.covariance for m in mine]) - [t.covariance for t in theirs]
    assert np.abs(covariances).max() < 1e-9
    scores = analytics7d.replay_summary(events, [*node.outputs, *reference.outputs_on(key)])
    ours, ref = scores["states_7d"][STUDENT_ESTIMATOR_7D], scores["states_7d"][ESTIMATOR_7D]
    for state in STATE_7D:
        assert ours["rmse"][state] == pytest.approx(ref["rmse"][state], abs=1e-9)
        assert 0.5 < ours["coverage_1sigma"][state] < 0.8, (state, ours)


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex is not installed")
@pytest.mark.parametrize("folder", ["stencil", "solutions"])
@pytest.mark.parametrize("part", ["ukf2d", "ukf7d"])
def test_written_solutions_compile(part: str, folder: str, tmp_path: Path) -> None:
    for path in (ROOT / folder).iterdir():
        if path.suffix in (".tex", ".png"):
            shutil.copy(path, tmp_path)
    name = f"{part}_written_solutions"
    result = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", f"{name}.tex"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stdout[-2000:]
    assert (tmp_path / f"{name}.pdf").stat().st_size > 10_000
    assert "Overfull \\hbox" not in (tmp_path / f"{name}.log").read_text(), "a line off the page"
