"""The key-expression scheme."""

from __future__ import annotations

import pytest

from pidrone.interfaces import Keys, ground_truth_t, range_t, state_t, ukf_stats_t
from pidrone.interfaces.keys import ANY, message_type_for, parse, sanitize_chunk


def test_keys_of_one_drone() -> None:
    keys = Keys("d1")
    assert keys.range == "pidrone/d1/sensor/range"
    assert keys.imu == "pidrone/d1/sensor/imu"
    assert keys.truth == "pidrone/d1/truth/state"
    assert keys.state("ukf2d") == "pidrone/d1/state/ukf2d"
    assert keys.analysis("ema") == "pidrone/d1/analysis/ema"
    assert keys.alive("simulator") == "pidrone/d1/alive/simulator"
    assert Keys(ANY).state() == "pidrone/*/state/*"


def test_unsafe_drone_names_are_refused_or_cleaned() -> None:
    with pytest.raises(ValueError):
        Keys("a/b")
    assert sanitize_chunk("my drone*#1") == "my_drone__1"
    assert sanitize_chunk("") == "drone"


def test_parse_and_types() -> None:
    parsed = parse("pidrone/d1/state/ukf2d_student")
    assert parsed is not None and (parsed.drone, parsed.kind, parsed.name) == (
        "d1",
        "state",
        "ukf2d_student",
    )
    assert parse("other/d1/state/x") is None
    assert message_type_for("pidrone/d1/sensor/range") is range_t
    assert message_type_for("pidrone/d1/truth/state") is ground_truth_t
    assert message_type_for("pidrone/d1/state/ema") is state_t
    assert message_type_for("pidrone/d1/analysis/ukf2d") is ukf_stats_t
    assert message_type_for("pidrone/d1/alive/ukf2d") is None
