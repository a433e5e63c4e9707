"""The zygote's side of the child: import the framework once, then fork one worker per run.

:mod:`.child` becomes this when its config says ``"serve"``; :mod:`pidrone.grader.sandbox.zygote`
is the parent's side. Runs in the sandbox (a file of ``CHILD_FILES``) but never runs student
code: each worker it forks lives exactly as a run in a process of its own would, through the
``work`` the child hands over.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import tempfile
from collections.abc import Callable
from typing import Any, NoReturn

from pidrone.grader.sandbox import confine

Work = Callable[[dict[str, Any]], NoReturn]


def serve_zygote(control_fd: int, preload: Callable[[], None], work: Work) -> NoReturn:
    """Import the framework once (``preload``), then fork one worker per request, one at a time.

    A request is a datagram on the control socket: the run's config (JSON) with four file
    descriptors, the run's stdin, stdout, stderr and result pipe. The worker takes them, leaves
    the control socket behind and lives exactly as a run in a process of its own would
    (``work``); the zygote waits for it and answers ``{"exit": code, "cpu": seconds}`` (a
    signal as 128 + its number, as init reports one). The zygote never runs student code and
    cannot be reached from a worker: undumpable (no ptrace), and each worker is confined in a
    Landlock domain of its own that scopes signals (see :mod:`pidrone.grader.sandbox.zygote`).
    """
    control = socket.socket(fileno=control_fd)
    try:
        preload()
        confine.make_undumpable()
        control.sendall(b'{"ready": true}')
    except Exception as exc:
        with contextlib.suppress(OSError):
            control.sendall(json.dumps({"failed": f"{type(exc).__name__}: {exc}"}).encode())
        os._exit(3)
    while True:
        try:
            message, fds, _, _ = socket.recv_fds(control, 1 << 16, 4)
        except OSError:
            os._exit(0)
        if not message or len(fds) != 4:
            os._exit(0)  # the grader is gone (or said nothing sensible): so are we
        worker = os.fork()
        if worker == 0:
            control.close()
            _become_worker(json.loads(message), fds, work)
        for fd in fds:
            os.close(fd)
        while True:
            try:
                _, status, usage = os.wait4(worker, 0)
                break
            except InterruptedError:
                continue
        code = os.waitstatus_to_exitcode(status)
        report = {"exit": code if code >= 0 else 128 - code, "cpu": usage.ru_utime + usage.ru_stime}
        try:
            control.sendall(json.dumps(report).encode())
        except OSError:
            os._exit(0)


def _become_worker(config: dict[str, Any], fds: list[int], work: Work) -> NoReturn:
    """In a freshly forked worker: take the run's pipes as stdin, stdout, stderr and the
    result pipe, move into its scratch folder and run it."""
    stdin_fd, stdout_fd, stderr_fd, result_fd = fds
    os.setsid()
    for source, target in ((stdin_fd, 0), (stdout_fd, 1), (stderr_fd, 2)):
        os.dup2(source, target)
        os.close(source)
    scratch = str(config["scratch"])
    os.chdir(scratch)
    os.environ["HOME"] = os.environ["TMPDIR"] = scratch
    tempfile.tempdir = None
    work({**config, "result_fd": result_fd, "forked": True})
