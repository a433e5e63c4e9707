"""``pidrone topic info KEY`` (``rostopic info``): a key's type, its publishers with their
sessions, services and rates, and its subscribers; with two publishers on ``sensor/range``
(the simulator and ``ir_driver``), ``topic info``, ``hz`` and ``doctor`` each warn."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from pidrone.interfaces import Keys
from tests.support.processes import Processes
from tests.support.waiting import wait_until

pytestmark = pytest.mark.zenoh

CLI = [sys.executable, "-m", "pidrone.services.tools.cli"]


def run(env: dict[str, str], *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*CLI, *argv], env={**env, "COLUMNS": "300"}, capture_output=True, text=True, timeout=60
    )


def test_two_publishers_on_the_range_key_are_named_and_warned_of(
    procs: Processes, env: dict[str, str], keys: Keys
) -> None:
    sim = procs.service("simulator")
    sim.wait_running()
    ema = procs.service("ema")
    ema.wait_running()
    answers: list[dict] = []

    def heard_a_publisher() -> bool:  # the simulator starts once its keys are subscribed
        answers.append(json.loads(run(env, "topic", "info", "sensor/range", "--json").stdout))
        return bool(answers[-1]["keys"] and answers[-1]["keys"][0]["publishers"])

    assert wait_until(heard_a_publisher, 60.0, interval=0.5), answers
    single = answers[-1]
    (entry,) = single["keys"]
    assert [p["service"] for p in entry["publishers"]] == ["simulator"]
    assert entry["warning"] is None
    assert "simulator" in single["alive"][keys.drone]

    ir = procs.service("ir_driver", "--backend", "sim")
    ir.wait_running()
    ir.wait_for_stderr("publishing")
    done = run(env, "topic", "info", "sensor/range", "--json", "--seconds", "3")
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    assert document["listened"] == keys.range and set(document) >= {"keys", "alive", "seconds"}
    (entry,) = document["keys"]
    assert entry["key"] == keys.range and entry["types"] == ["range_t"]
    publishers = {p["service"]: p for p in entry["publishers"]}
    assert set(publishers) == {"simulator", "ir_driver"}, entry["publishers"]
    sessions = {p["session"] for p in publishers.values()}
    # a Zenoh id as Zenoh writes it: 128 bits in hex, without leading zeros (1 id in 16 has 31)
    assert len(sessions) == 2 and all(re.fullmatch(r"[0-9a-f]{1,32}", s) for s in sessions)
    assert all(p["drone"] == keys.drone and p["messages"] > 0 for p in publishers.values())
    assert publishers["ir_driver"]["frame_ids"] == ["range_vertical"]
    subscribers = {s["service"] for s in entry["subscribers"]}
    assert "ema" in subscribers, entry["subscribers"]
    assert entry["warning"] and "2 publishers at once" in entry["warning"]

    text = run(env, "topic", "info", "sensor/range").stdout
    assert "publishers: 2" in text and f"{keys.drone}/ir_driver (session " in text, text
    assert "warning: " in text

    hz = run(env, "hz", "sensor/range", "--count", "3")
    assert hz.returncode == 0, hz.stderr
    assert "has 2 publishers at once (sessions;" in hz.stderr, hz.stderr  # their source_info

    doctor = run(env, "doctor", "--seconds", "3")
    assert f"{keys.range} has 2 publishers at once" in " ".join(doctor.stdout.split()), (
        doctor.stdout
    )
    for proc in (ir, ema, sim):
        proc.stop()


def test_topic_info_of_a_silent_key_says_so(procs: Processes, env: dict[str, str]) -> None:
    ema = procs.service("ema")
    ema.wait_running()
    done = run(env, "topic", "info", "sensor/imu", "--seconds", "1")
    assert done.returncode == 1, done.stdout + done.stderr  # nothing heard, nobody subscribes
    assert "publishers: 0" in done.stdout and "subscribers: 0" in done.stdout, done.stdout
    ema.stop()


def test_through_a_router_a_client_still_names_the_publishing_session(
    procs: Processes, env: dict[str, str], endpoint: str, keys: Keys
) -> None:
    """A client session's admin space knows no routes: the subscribers are "some" (a matching
    publisher says so), and the publisher is still told by the session that stamped its
    samples, through the router."""
    router = procs.cli("router", "--listen", endpoint, name="router")
    router.wait_for_stderr("listening on " + endpoint)
    ema = procs.service("ema", "--connect", endpoint)
    ema.wait_running()
    sim = procs.service("simulator", "--connect", endpoint)
    sim.wait_running()
    answers: list[dict] = []

    def heard() -> bool:
        done = run(env, "topic", "info", "sensor/range", "--json", "--connect", endpoint)
        answers.append(json.loads(done.stdout))
        return bool(answers[-1]["keys"] and answers[-1]["keys"][0]["publishers"])

    assert wait_until(heard, 60.0, interval=0.5), answers
    (entry,) = answers[-1]["keys"]
    (publisher,) = entry["publishers"]
    assert re.fullmatch(r"[0-9a-f]{1,32}", publisher["session"]), publisher
    assert entry["subscribers"] is None and entry["any_subscriber"] is True
    assert entry["warning"] is None
    for proc in (sim, ema, router):
        proc.stop()
