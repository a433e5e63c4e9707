"""A stop signal that comes while the main thread holds the lock of the Event it sets.

Python runs a signal handler in the main thread between two bytecodes; when those are inside
``Event.wait`` on the very Event the handler sets, the handler's ``Event.set`` waits for a lock
its own thread holds. Here the main thread takes that lock by hand and signals itself, so the
moment comes every time instead of once in a few hundred runs."""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import os, signal, threading, time
    from pidrone.services.runner import install_stop_signals

    stop, stopped = threading.Event(), threading.Event()
    install_stop_signals(stop, stopped.set)
    with stop._cond:  # as Event.wait holds it between two waits
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)  # the handler runs here, the lock held
    assert stop.wait(5.0) and stopped.wait(5.0), "the stop never came"
    print("stopped")
    """
)


def test_a_stop_signal_inside_event_wait_still_stops() -> None:
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0 and done.stdout.strip() == "stopped", done.stderr


def test_a_second_stop_signal_exits_at_once() -> None:
    script = SCRIPT.replace(
        'print("stopped")', "os.kill(os.getpid(), signal.SIGINT)\ntime.sleep(5)"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 128 + 2, done.stderr
