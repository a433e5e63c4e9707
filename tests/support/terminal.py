"""A subprocess on a pseudo-terminal of its own, as a user's shell runs it: the terminal is its
controlling terminal, so writing Ctrl-C (``\\x03``) to it makes the kernel send SIGINT to the
whole foreground process group, the process and its children alike, exactly as a keyboard
does."""

from __future__ import annotations

import contextlib
import fcntl
import os
import pty
import signal
import subprocess
import termios
import threading
from pathlib import Path
from typing import IO

import pytest

from tests.support.waiting import wait_until


def _take_terminal() -> None:
    # In the child, after setsid (start_new_session): stdin, the pty, becomes its terminal.
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)


class Terminal:
    """``argv`` with its stdin and stderr on a new pty (stdout too unless ``stdout`` is
    given); everything written to the pty is kept in ``text()``."""

    def __init__(
        self,
        argv: list[str],
        env: dict[str, str],
        stdout: IO[bytes] | None = None,
        cwd: Path | None = None,
    ) -> None:
        self.argv = argv
        master, slave = pty.openpty()
        self._master = master
        self._chunks: list[bytes] = []
        self._lock = threading.Lock()
        self.popen = subprocess.Popen(
            argv,
            stdin=slave,
            stdout=stdout if stdout is not None else slave,
            stderr=slave,
            env=env,
            cwd=cwd,
            start_new_session=True,
            preexec_fn=_take_terminal,
        )
        os.close(slave)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self._master, 65536)
            except OSError:  # EIO: every holder of the pty's other end has closed it
                return
            if not data:
                return
            with self._lock:
                self._chunks.append(data)

    def text(self) -> str:
        with self._lock:
            return b"".join(self._chunks).decode(errors="replace")

    def wait_for(self, text: str, timeout: float = 30.0, count: int = 1) -> None:
        """Wait until the terminal shows ``text`` ``count`` times; fail if the process ends."""
        wait_until(
            lambda: self.text().count(text) >= count or self.popen.poll() is not None, timeout
        )
        if self.text().count(text) < count:
            pytest.fail(f"no {text!r} x{count} on the terminal of {self.argv}:\n{self.text()}")

    def ctrl_c(self) -> None:
        """Type Ctrl-C."""
        os.write(self._master, b"\x03")

    def wait_exit(self, timeout: float = 30.0) -> int:
        try:
            code = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{self.argv} did not exit within {timeout:g} s:\n{self.text()}")
        self._reader.join(5.0)
        return code

    def close(self) -> None:
        """Kill whatever is left of its process group and close the pty."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(5)
        with contextlib.suppress(OSError):
            os.close(self._master)

    def __enter__(self) -> Terminal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
