"""The wall clock of a sandboxed run charges the run's own time, not a busy machine's: the time
its processes waited for a CPU stretches the limit (up to a cap), so honest code on a loaded
machine is not called a hang, and a wait that never ends still is.

The child here is a plain process that answers after sleeping; how long it "waited for a CPU"
is scripted through the Processes it is watched with, so the test does not depend on how busy
the machine really is."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from pidrone.grader.sandbox.processes import Processes
from pidrone.grader.sandbox.run import SandboxLimits
from pidrone.grader.sandbox.supervision import WAIT_CREDIT_CAP, PopenChild, Run, supervise

HEAD = b'{"confined": {}}\n'
ANSWER = b'{"status": "ok", "result": {"answered": true}, "detail": ""}'


class ScriptedWait(Processes):
    """The run's processes, with their CPU wait made to grow at ``share`` of the wall clock
    (1.0: the run waited for a CPU the whole time, as on a machine with many more runnable
    tasks than cores)."""

    def __init__(self, leader: int, share: float) -> None:
        super().__init__(leader, namespaced=False, uid=None)
        self.share = share
        self.t0 = time.monotonic()

    def cpu_wait_seconds(self) -> float:
        return self.share * (time.monotonic() - self.t0)


def run_child(sleep_s: float, wall_s: float, share: float) -> Run:
    """A child that sends its head line, sleeps ``sleep_s`` and answers, supervised with a
    wall clock of ``wall_s`` while it 'waits for a CPU' ``share`` of the time."""
    answer_r, answer_w = os.pipe2(os.O_CLOEXEC)
    code = (
        "import os, sys, time\n"
        f"fd = {answer_w}\n"
        f"os.write(fd, {HEAD!r})\n"
        f"time.sleep({sleep_s})\n"
        f"os.write(fd, {ANSWER!r})\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        pass_fds=(answer_w,),
        start_new_session=True,
    )
    os.close(answer_w)
    limits = SandboxLimits(wall_s=wall_s, cpu_s=5.0, startup_s=30.0)
    processes = ScriptedWait(proc.pid, share)
    return supervise(
        PopenChild(proc), answer_r, b"", limits, processes, time.monotonic(), b"\0never\0"
    )


def test_without_waiting_for_a_cpu_the_wall_clock_ends_a_sleeper_on_time() -> None:
    run = run_child(sleep_s=5.0, wall_s=0.5, share=0.0)
    assert run.killed == "timeout"
    assert run.submission_s is not None and run.submission_s < 3.0


def test_time_spent_waiting_for_a_cpu_is_not_charged() -> None:
    """It 'waited' 40 % of the time: 0.75 s of sleep fits a 0.5 s limit stretched by what the
    machine took (the limit's own 0.5 s of the run's time has passed after 0.83 s)."""
    run = run_child(sleep_s=0.75, wall_s=0.5, share=0.4)
    assert run.killed is None, run
    assert run.answer.endswith(ANSWER)


@pytest.mark.parametrize("share", [0.9, 1.0])
def test_the_stretch_has_a_cap(share: float) -> None:
    """However much it waits, a run ends by the limit stretched WAIT_CREDIT_CAP times more."""
    run = run_child(sleep_s=30.0, wall_s=0.5, share=share)
    assert run.killed == "timeout"
    assert run.submission_s is not None and run.submission_s < 0.5 * (1 + WAIT_CREDIT_CAP) + 2.0
