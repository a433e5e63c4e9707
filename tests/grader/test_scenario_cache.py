"""The canned flights' cache: what comes back from disk is what was computed, a damaged file
is made again, and a change to the code that makes the flights is a new file."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator
from pathlib import Path

import pytest

from pidrone.grader import prepare, references, scenario_cache, scenarios
from pidrone.grader.assignments import ukf7d
from pidrone.services.ema import EmaConfig
from pidrone.services.tools import cli

SCENARIO = scenarios.Scenario("hover", "hover", 21, 3.0)  # short: the cache, not the flight


@pytest.fixture
def fresh(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    monkeypatch.setenv(scenario_cache.CACHE_ENV, str(tmp_path))
    references.clear_caches()
    yield tmp_path
    references.clear_caches()


def test_what_comes_back_is_what_was_computed(fresh: Path) -> None:
    computed = references.prepare(SCENARIO)
    files = list(fresh.glob("*.json"))
    assert len(files) == 1 and files[0].name.startswith("hover-21-3-")
    references.clear_caches()
    cached = references.prepare(SCENARIO)
    assert cached is not computed
    assert cached.sensor_events == computed.sensor_events
    assert cached.collector.summary() == computed.collector.summary()
    assert cached.collector.truth.utimes == computed.collector.truth.utimes
    assert cached.collector.truth.z == computed.collector.truth.z
    for name, track in computed.collector.estimators.items():
        assert vars(cached.collector.estimators[name]) == vars(track)


def test_a_damaged_file_is_made_again(fresh: Path) -> None:
    computed = references.prepare(SCENARIO)
    (path,) = fresh.glob("*.json")
    path.write_text('{"format": 1, "sensors": [')
    references.clear_caches()
    again = references.prepare(SCENARIO)
    assert again.collector.summary() == computed.collector.summary()
    assert scenario_cache.load(path.stem) is not None, "rewritten whole"


def test_other_code_is_another_file(fresh: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    references.prepare(SCENARIO)
    references.clear_caches()
    monkeypatch.setattr(references, "_code_digest", lambda: "changed")
    references.prepare(SCENARIO)
    assert len(list(fresh.glob("*.json"))) == 2


def test_another_reference_setting_is_another_key(monkeypatch: pytest.MonkeyPatch) -> None:
    before = references._code_digest()
    other = dataclasses.replace(references.REFERENCE_CONFIGS, ema=EmaConfig(alpha=0.5))
    monkeypatch.setattr(references, "REFERENCE_CONFIGS", other)
    references._code_digest.cache_clear()
    try:
        assert references._code_digest() != before
    finally:
        references._code_digest.cache_clear()  # computed again with the real settings


def test_an_unwritable_cache_only_costs_the_work(tmp_path: Path, monkeypatch) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv(scenario_cache.CACHE_ENV, str(blocker / "cache"))
    references.clear_caches()
    try:
        assert references.prepare(SCENARIO).sensor_events
    finally:
        references.clear_caches()


def test_grade_prepare_fills_the_cache_once(
    fresh: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    short = tuple(dataclasses.replace(s, duration=2.0) for s in scenarios.SCENARIOS)
    short_7d = tuple(dataclasses.replace(s, duration=2.0) for s in ukf7d.SCENARIOS_7D)
    monkeypatch.setattr(prepare, "SCENARIOS", short)  # the command, not the flights' length
    monkeypatch.setattr(prepare, "SCENARIOS_7D", short_7d)
    assert cli.main(["grade", "prepare"]) == 0
    made = {p.name: p.stat().st_mtime_ns for p in fresh.glob("*.json")}
    assert len(made) == len(short) + len(short_7d)
    assert len([name for name in made if name.startswith("7d-")]) == len(short_7d)
    references.clear_caches()
    ukf7d.flight_7d.cache_clear()
    assert cli.main(["grade", "prepare"]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in fresh.glob("*.json")} == made
    assert capsys.readouterr().err.count("already there") == len(short) + len(short_7d)
    # a 7-D grade's flights come from the disk now: nothing is simulated again
    ukf7d.flight_7d.cache_clear()
    monkeypatch.setattr(ukf7d, "simulated_events", lambda *a: pytest.fail("simulated again"))
    sensors, reference = ukf7d.flight_7d(short_7d[0])
    assert sensors and reference["truth"] and reference["scores"]["count"] > 0
    ukf7d.flight_7d.cache_clear()


def test_grade_prepare_says_when_it_cannot_write(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv(scenario_cache.CACHE_ENV, str(blocker / "cache"))
    monkeypatch.setattr(prepare, "SCENARIOS", (SCENARIO,))
    monkeypatch.setattr(prepare, "SCENARIOS_7D", ())
    references.clear_caches()
    try:
        assert cli.main(["grade", "prepare"]) == 1
    finally:
        references.clear_caches()
    assert "not cached: hover" in capsys.readouterr().err


def test_the_reference_filters_own_lines_stay_off_a_grades_output(
    fresh: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """ukf2d starts over after the IR dropout flight's gap, as it should; a grade making that
    flight's reference run says nothing of it (it printed two lines in every cold grade)."""
    dropout = next(s for s in scenarios.SCENARIOS if s.profile == "ir-dropout")
    with caplog.at_level(logging.INFO, logger="pidrone"):
        references.prepare(dropout)
        logging.getLogger("pidrone.grader").warning("the grader's own line")
    said = [r.getMessage() for r in caplog.records]
    assert not [m for m in said if "starting over" in m], said
    assert "the grader's own line" in said
