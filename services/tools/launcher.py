"""Keep a set of service processes running: each one started as its own process, restarted
with a growing delay when it dies (never when it exits with a configuration error, or stops at
an unfinished TODO), and all stopped cleanly together (SIGINT, then SIGTERM, then SIGKILL).

``pidrone up`` (``pidrone.services.tools.up``) and ``pidrone demo`` run their services through
it; which services to start, with which options, is ``launch_plan``'s job.

Each service runs in a process group of its own, so a signal meant for the whole set (Ctrl-C
on a terminal, which signals the foreground process group, or ``kill -INT -PGID``) reaches the
launcher alone, and the launcher passes it on once. Sent to the group, a service would
otherwise get SIGINT twice, from the signal and from the launcher, and take the second as
"stop now" (the dashboard's web server ended in 40 lines of traceback, the others in
``SystemExit`` at interpreter shutdown). Outside the launcher's group, nothing would stop a
service whose launcher was killed outright: on Linux each one asks the kernel for SIGTERM
when its launcher dies.
"""

from __future__ import annotations

import argparse
import ctypes
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from pidrone.services.student import EXIT_UNFINISHED

log = logging.getLogger("pidrone.launcher")

RESTART_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)
STOP_GRACE_S = 5.0
EXIT_CONFIG = 2  # what a service (and argparse) exits with for a wrong option
STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM, signal.SIGHUP})
SI_KERNEL = 0x80  # siginfo's si_code of a signal the kernel sent: the terminal's Ctrl-C
PR_SET_PDEATHSIG = 1  # prctl(2): the signal a process gets when its parent dies


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP, waited for rather than handled, so that their origin is
    known: ``wait(timeout)`` returns the signal that came (or None), and ``from_terminal`` says
    whether it was the terminal's Ctrl-C (for the log line)."""

    def __init__(self) -> None:
        self.received: int | None = None
        self.from_terminal = False

    def __enter__(self) -> StopSignals:
        # A signal that arrives while unblocked (a child being started) runs this handler.
        for sig in STOP_SIGNALS:
            signal.signal(sig, self._handled)
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        return self

    def __exit__(self, *exc: object) -> None:
        # Still blocked: a second Ctrl-C while the services stop changes nothing (the stop
        # goes on to SIGTERM, then SIGKILL, by itself).
        return None

    def _handled(self, signum: int, _frame: object) -> None:
        if self.received is None:
            self.received = signum

    def wait(self, timeout: float) -> int | None:
        """Sleep up to ``timeout`` s; the stop signal received, or None."""
        if self.received is None:
            info = signal.sigtimedwait(STOP_SIGNALS, timeout)
            if info is not None:
                self.received = info.si_signo
                self.from_terminal = info.si_signo == signal.SIGINT and info.si_code == SI_KERNEL
        return self.received


@dataclass
class ServiceProcess:
    name: str
    argv: list[str]
    finite: bool = False  # exits by itself when done (a simulator with --duration)
    module: str | None = None  # run as `python -m MODULE ARGV` rather than `pidrone run NAME`
    proc: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0
    done: bool = False
    output: IO | None = field(default=None, repr=False)
    args: argparse.Namespace | None = field(default=None, repr=False)  # its options, parsed


def die_with_launcher() -> Callable[[], None] | None:
    """What a child runs before its program (Linux; None elsewhere): SIGTERM to it when the
    launcher dies, which it then handles as a stop. A launcher killed outright (SIGKILL, a test's
    cleanup) would otherwise leave its services running, outside any group a kill can name.
    The kernel's "parent" is the thread that started the child: the launcher starts every
    service from the thread that runs it."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up here: the child only calls it
    launcher = os.getpid()

    def in_child() -> None:
        prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
        if os.getppid() != launcher:  # it died before prctl took effect
            os._exit(1)

    return in_child


class Launcher:
    """Keeps a set of service processes running."""

    def __init__(
        self,
        services: list[ServiceProcess],
        common_argv: list[str],
        log_dir: Path | None = None,
        max_restarts: int = len(RESTART_BACKOFF_S),
    ) -> None:
        self.services = services
        self.common_argv = common_argv
        self.log_dir = log_dir
        self.max_restarts = max_restarts
        self.events: list[str] = []
        self.failure = ""  # why the whole set must stop (a configuration error)

    def command(self, service: ServiceProcess) -> list[str]:
        if service.module is not None:
            return [sys.executable, "-m", service.module, *service.argv, *self.common_argv]
        return [
            sys.executable,
            "-m",
            "pidrone.services.tools.cli",
            "run",
            service.name,
            *service.argv,
            *self.common_argv,
        ]

    def _spawn(self, service: ServiceProcess) -> None:
        stdout = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            service.output = open(self.log_dir / f"{service.name}.log", "a")  # noqa: SIM115
            stdout = service.output
        # A child inherits the signal mask: StopSignals blocks the stop signals in this process,
        # and the service must receive them.
        blocked = signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        try:
            service.proc = subprocess.Popen(
                self.command(service),
                stdout=stdout,
                stderr=subprocess.STDOUT if stdout else None,
                stdin=subprocess.DEVNULL,
                process_group=0,  # a group of its own: stop signals come from the launcher only
                preexec_fn=die_with_launcher(),
            )
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        log.info("started %s (pid %d)", service.name, service.proc.pid)

    def start(self, names: list[str] | None = None) -> None:
        for service in self.services:
            if names is None or service.name in names:
                self._spawn(service)

    def poll(self) -> None:
        """Report and restart services that died; call this regularly."""
        now = time.monotonic()
        for service in self.services:
            if service.done or service.proc is None:
                continue
            code = service.proc.poll()
            if code is None:
                continue
            if code == 0 and service.finite:
                service.done = True
                continue
            if code == EXIT_CONFIG:
                self.failure = (
                    f"{service.name} exited with code {EXIT_CONFIG}, a configuration error (its "
                    "log above says which): not restarting it, stopping all services"
                )
                self._report(self.failure)
                service.done = True
                continue
            if code == EXIT_UNFINISHED:
                self._report(
                    f"{service.name} stopped at an unfinished TODO (see its log); not restarting it"
                )
                service.done = True
                continue
            if service.next_start == 0.0:
                how = f"signal {-code}" if code < 0 else f"code {code}"
                if service.restarts >= self.max_restarts:
                    self._report(
                        f"{service.name} exited with {how}; gave up after "
                        f"{service.restarts} restarts"
                    )
                    service.done = True
                    continue
                delay = RESTART_BACKOFF_S[min(service.restarts, len(RESTART_BACKOFF_S) - 1)]
                self._report(f"{service.name} exited with {how}; restarting in {delay:g} s")
                service.next_start = now + delay
            elif now >= service.next_start:
                service.restarts += 1
                service.next_start = 0.0
                self._spawn(service)

    def _report(self, text: str) -> None:
        self.events.append(text)
        log.warning("%s", text)

    def running(self, name: str) -> bool:
        service = next(s for s in self.services if s.name == name)
        return service.proc is not None and service.proc.poll() is None

    def finished(self, name: str) -> bool:
        return next(s for s in self.services if s.name == name).done

    def stop(self) -> None:
        """SIGINT every service, then SIGTERM, then SIGKILL for any still running: each signal
        once, as the services hear only the launcher."""
        live = [s.proc for s in self.services if s.proc is not None and s.proc.poll() is None]
        for sig, grace in (
            (signal.SIGINT, STOP_GRACE_S),
            (signal.SIGTERM, 2.0),
            (signal.SIGKILL, 2.0),
        ):
            for proc in live:
                if proc.poll() is None:
                    proc.send_signal(sig)
            deadline = time.monotonic() + grace
            while time.monotonic() < deadline and any(p.poll() is None for p in live):
                time.sleep(0.05)
            live = [p for p in live if p.poll() is None]
            if not live:
                break
            log.warning("%d service(s) ignored %s", len(live), sig.name)
        for service in self.services:
            if service.output is not None:
                service.output.close()
