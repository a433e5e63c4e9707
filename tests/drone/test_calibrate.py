"""``pidrone calibrate imu`` against the simulated flight controller, then the bridge using it."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pidrone.services.hardware.mavlink_fc_model import Motion
from pidrone.services.hardware.mavlink_imu import GRAVITY, ImuCalibration
from pidrone.services.hardware.mavlink_sim_device import SimFlightController, free_udp_port
from pidrone.services.tools import calibrate

from .test_imu_bridge import accelerations, running_bridge

pytestmark = pytest.mark.zenoh

BIAS = (0.3, -0.2, 0.45)  # m/s², FRD


def calibrate_args(port: int, out: Path, *flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    calibrate.add_arguments(parser)
    argv = ["--mavlink", f"udpin:127.0.0.1:{port}", "--out", str(out), "--seconds", "1"]
    return parser.parse_args([*argv, *flags])


@pytest.fixture
def port() -> int:
    return free_udp_port()


def test_finds_a_known_bias_and_the_bridge_then_reads_zero(port, tmp_path, capsys):
    out = tmp_path / "config" / "imu_calibration.json"
    motion = Motion(accel_bias_frd=BIAS, accel_noise=0.02)
    with SimFlightController(("127.0.0.1", port), motion) as fc:
        assert calibrate.calibrate_main(calibrate_args(port, out)) == 0
        asked = [r.message for r in fc.requests]
    assert asked == ["HIGHRES_IMU"]  # a calibration needs no ATTITUDE
    saved = json.loads(out.read_text())
    np.testing.assert_allclose(saved["accel_offset_frd_mps2"], BIAS, atol=0.015)
    assert saved["message"] == "HIGHRES_IMU" and saved["samples"] >= 50
    assert saved["accel_mean_frd_mps2"][2] == pytest.approx(-GRAVITY + BIAS[2], abs=0.015)
    assert f"saved to {out}" in capsys.readouterr().out
    # The bridge with that file: the bias is gone, also tilted; without it, it shows.
    tilted = Motion(roll=0.2, pitch=0.1, accel_bias_frd=BIAS, accel_noise=0.02)
    results = {}
    for name, calibration in (("with", out), ("without", tmp_path / "none.json")):
        with (
            running_bridge(port, calibration) as run,
            SimFlightController(("127.0.0.1", port), tilted),
        ):
            results[name] = accelerations(run.wait_for(60)).mean(axis=0)
    np.testing.assert_allclose(results["with"], [0, 0, 0], atol=0.02)
    assert np.linalg.norm(results["without"]) == pytest.approx(np.linalg.norm(BIAS), abs=0.03)


@pytest.mark.parametrize(
    ("motion", "complaint"),
    [
        (Motion(wobble=1.5, accel_noise=0.02), "the drone is not still"),
        (Motion(roll=math.radians(20)), "the drone is not level: gravity reads 20.0° off"),
    ],
    ids=["moving", "tilted"],
)
def test_refuses_a_drone_that_moves_or_is_not_level(port, tmp_path, capsys, motion, complaint):
    out = tmp_path / "cal.json"
    with SimFlightController(("127.0.0.1", port), motion):
        assert calibrate.calibrate_main(calibrate_args(port, out)) == 1
    assert complaint in capsys.readouterr().err
    assert not out.exists()


def test_refuses_when_no_imu_data_comes(port, tmp_path, capsys):
    refuse_all = ["HIGHRES_IMU", "SCALED_IMU", "RAW_IMU"]
    with SimFlightController(("127.0.0.1", port), refuse=refuse_all):
        code = calibrate.calibrate_main(calibrate_args(port, tmp_path / "c.json", "--timeout", "2"))
    assert code == 1
    assert "no IMU data from the flight controller" in capsys.readouterr().err


def test_refuses_when_nothing_answers(port, tmp_path, capsys):
    args = calibrate_args(port, tmp_path / "c.json", "--timeout", "0.5")
    assert calibrate.calibrate_main(args) == 1
    assert "no heartbeat from the flight controller" in capsys.readouterr().err


def test_bad_input_exits_2_or_1_with_a_clear_line(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    calibrate.add_arguments(parser)
    assert calibrate.calibrate_main(parser.parse_args(["--mavlink", "bogus"])) == 2
    assert "cannot read --mavlink 'bogus'" in capsys.readouterr().err
    assert calibrate.calibrate_main(parser.parse_args(["--seconds", "0"])) == 2
    missing = parser.parse_args(["--mavlink", f"serial:{tmp_path}/ttyNOPE0"])
    assert calibrate.calibrate_main(missing) == 1
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err


def test_offsets_of_level_still_samples():
    rng = np.random.default_rng(0)
    samples = np.array([0.1, -0.05, -GRAVITY + 0.2]) + rng.normal(0, 0.01, (500, 3))
    offset, std, tilt = calibrate.offsets_from(samples, max_std=0.2)
    np.testing.assert_allclose(offset, [0.1, -0.05, 0.2], atol=0.003)
    assert std.max() < 0.02 and tilt < 1.0
    fixed = samples.mean(axis=0) - ImuCalibration(tuple(offset)).offset
    np.testing.assert_allclose(fixed, [0, 0, -GRAVITY], atol=1e-9)
