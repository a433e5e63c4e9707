"""``pidrone sim-fc --help`` teaches a user what it is for and how to use it; the notes for
the code's readers (its fault methods) stay in its docstring."""

from __future__ import annotations

import pytest

from pidrone.services.tools import cli


def test_sim_fc_help_is_for_its_users(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["sim-fc", "--help"])
    shown = capsys.readouterr().out
    for internal in ("Faults on demand", "stop_heartbeats", "inject_bad_samples", "its loop"):
        assert internal not in shown, internal
    assert "pidrone run imu_bridge --mavlink udpin:127.0.0.1:14550" in shown
    assert "pidrone calibrate imu --mavlink udpin:127.0.0.1:14550" in shown
    assert "--record-odometry" in shown and "Ctrl-C" in shown
