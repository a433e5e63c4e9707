"""A split run (``run_parts(..., split=True)``): half of the scenario replays run in a second
process of the same sandboxed run. It must answer exactly as the run in one process does, and
fail the same way at the same part when the second process exits, crashes or hangs."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from pidrone.grader.grade import PURE_TASKS, scenario_parts
from pidrone.grader.options import PURE_LIMITS
from pidrone.grader.references import flight_inputs
from pidrone.grader.sandbox import isolation, zygote
from pidrone.grader.sandbox.parts import Part, helper_parts, run_parts
from pidrone.grader.sandbox.run import SandboxLimits
from pidrone.grader.scenarios import SCENARIOS
from pidrone.interfaces import decode, encode, range_t
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools import classroom

AVAILABLE = isolation.available_isolation()
MODES = [
    pytest.param(mode, marks=pytest.mark.skipif(base not in AVAILABLE, reason=f"no {base}"))
    for mode, base in (("bwrap", "bwrap"), ("bwrap-alone", "bwrap"), ("unshare", "unshare"))
]
pytestmark = [
    pytest.mark.skipif(not AVAILABLE, reason="no safe isolation on this machine"),
    pytest.mark.timeout(300),
]

MARK_SEQ = 424_242  # the range reading a hostile filter acts on
EVENTS = 300  # of each flight: enough for a few hundred filter steps, quick to replay
SHORT = SandboxLimits(wall_s=2.0, cpu_s=3.0)  # a hang costs this, twice

ACTIONS = {
    "exits": "os._exit(9)",
    "crashes": "os.kill(os.getpid(), signal.SIGSEGV)",
    "hangs": "while True: pass",
}


@pytest.fixture
def mode(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    name: str = request.param
    monkeypatch.setenv(isolation.ISOLATION_ENV, name.removesuffix("-alone"))
    monkeypatch.setenv(zygote.ZYGOTE_ENV, "0" if name.endswith("-alone") else "1")
    return name


def marked(events: list[list], seq: int) -> list[list]:
    """``events`` with the header seq of its tenth range reading set to ``seq``."""
    out = [list(e) for e in events]
    ranges = [e for e in out if e[1].endswith("/sensor/range")]
    msg = decode(bytes.fromhex(ranges[9][2]), range_t)
    msg.header.seq = seq
    ranges[9][2] = encode(msg).hex()
    return out


def hostile_solution(folder: Path, action: str) -> Path:
    """The reference solution, with an ``ir_data_callback`` that does ``action`` on the marked
    reading."""
    repo = classroom.write_solution(folder)
    path = repo / DEFAULT_STUDENT_FILE
    path.write_text(
        path.read_text()
        + textwrap.dedent(
            f"""

            import os as _os_for_the_test
            import signal

            os = _os_for_the_test
            _Honest = UKFStateEstimator2D


            class UKFStateEstimator2D(_Honest):
                def ir_data_callback(self, data):
                    if data.header.seq == {MARK_SEQ}:
                        {ACTIONS[action]}
                    return super().ir_data_callback(data)
            """
        )
    )
    return repo


def short_parts(marked_part: str | None = None) -> dict[str, Part]:
    """The probe, the pure checks and four short replays (``marked_part`` has the mark)."""
    replays = scenario_parts(SCENARIOS, SHORT)
    for sc in SCENARIOS:
        events = flight_inputs(sc).sensors[:EVENTS]
        if sc.name == marked_part:
            events = marked(events, MARK_SEQ)
        replays[sc.name] = Part("replay", {**replays[sc.name].params, "events": events}, SHORT,
                                rerun=False, parallel=True)  # fmt: skip
    pure = {name: Part(name, params, PURE_LIMITS) for name, params in PURE_TASKS.items()}
    return {"probe": Part("probe", {}, PURE_LIMITS), **pure, **replays}


def test_the_second_process_takes_every_other_scenario() -> None:
    parts = list(short_parts().values())
    names = list(short_parts())
    assert [names[i] for i in helper_parts(parts)] == [SCENARIOS[1].name, SCENARIOS[3].name]


@pytest.mark.parametrize("mode", MODES, indirect=True)
def test_a_split_run_answers_as_one_process_does(tmp_path: Path, mode: str) -> None:
    repo = classroom.write_solution(tmp_path / "solution")
    parts = short_parts()
    alone = run_parts(repo, parts, split=False)
    split = run_parts(repo, parts, split=True)
    assert {n: o.status for n, o in split.items()} == dict.fromkeys(parts, "ok")
    assert split == alone


@pytest.mark.parametrize("action", sorted(ACTIONS))
@pytest.mark.parametrize("mode", AVAILABLE[:1], indirect=True)  # where grades run here
def test_the_second_process_failing_fails_its_part_as_one_process_would(
    tmp_path: Path, mode: str, action: str
) -> None:
    target = SCENARIOS[1].name  # the second process's first scenario
    repo = hostile_solution(tmp_path / "hostile", action)
    parts = short_parts(marked_part=target)
    alone = run_parts(repo, parts, split=False)
    split = run_parts(repo, parts, split=True)
    statuses = {n: o.status for n, o in split.items()}
    assert statuses == {n: o.status for n, o in alone.items()}
    assert statuses[target] != "ok"
    before = list(parts)[: list(parts).index(target)]
    assert all(statuses[n] == "ok" for n in before)
    assert {n: split[n] for n in before} == {n: alone[n] for n in before}
    if action == "hangs":  # the same hang waits in the later flights: they are not tried
        assert statuses[SCENARIOS[2].name] == statuses[target] == "timeout"
    else:  # the later flights run again in a process of their own, and pass
        assert statuses[SCENARIOS[2].name] == statuses[SCENARIOS[3].name] == "ok"
