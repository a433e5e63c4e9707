"""Run a Markdown document's shell commands as its reader would, from where the reader stands.

What is a command. The lines of the document's code blocks (fenced, or indented four spaces)
whose first word is a command a reader types (``pidrone``, ``./pidrone``, ``cd``, ``git``,
``python``, ...; a leading ``VAR=value`` is allowed); a block whose first line is not one is
output or mathematics and is left alone. A line ending in ``\\`` goes on on the next one; a
``for ... done`` loop is one command.

Where the reader is. The runner keeps one shell state for the whole document, as the reader's
terminal does: each line runs in ``bash`` from the folder and with the environment the line
before it left (so ``cd``, ``cd -``, ``export`` and ``. venv/bin/activate`` carry over). A line
``<!-- doc-run: in DIR -->`` just before a block says "you are here": the block starts in DIR
(relative to the tree's root, or ``~/...``).

The doc's markers (written in the document, visible to its reader):

* ``# (REASON)`` at the end of a command line (after a comment's words, if any:
  ``# pip (on the drone)``): the line is not run here, for REASON, which is one of
  :data:`SKIP_REASONS` (an unknown reason is an error, so a typo never hides a line);
* ``<!-- not run here: REASON -->`` just before a block: no line of the block is run;
* ``<!-- doc-run: heavy -->`` just before a block: its lines run only in the heavy test
  (``make test-heavy``), because they take minutes or install the project; the fast test
  reports them as left to the heavy one.

``./pidrone`` and ``pidrone`` are the project's CLI: the tests put the project's virtual
environment first on ``PATH`` and run ``./pidrone`` as ``pidrone`` (the checkout's launcher
would only build a second ``.venv``).

Commands that run until Ctrl-C (``pidrone up``, ``dashboard``, ``foxglove``, ``watch``,
``run SERVICE``, ``router``, ``record``, ``bridge``, ``echo`` without ``-n``, ``sim-fc`` without
``--seconds``, ``hz`` without ``--count``, and any line ending in ``&``) are started on a terminal
of their own (a pseudo-terminal; a ``&`` job in a process group of its own), and left running while
the next lines run (the handout's "and in a second terminal"). One is stopped with Ctrl-C typed on
its terminal (the kernel's SIGINT to its foreground process group; a job gets SIGINT from the
runner, as ``kill %1`` sends it a signal), when the next command of the same kind starts (a reader
does not run two ``pidrone up`` at once), when a block starts with a command that ends by itself
(the reader has gone back to the first terminal), and at the end of the document, latest first.
Each must still be running when it is stopped (a service that exits by itself failed), and must
exit within :data:`STOP_TIMEOUT_S` with status 0 or 130 and no traceback. ``pidrone up`` is waited
for until its services say they are running, any other one until it says it runs (at most
:data:`HOLD_S` seconds), and then :data:`SETTLE_S` more for its first messages, before the next
line starts.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from tests.support.terminal import Terminal

# Why a line cannot run on a test machine: the marker's words, and what the test says.
SKIP_REASONS = {
    "on the drone": "needs the drone's hardware (I2C sensor, the flight controller's serial port)",
    "on GitHub": "needs a repository on GitHub",
    "with docker": "needs Docker and the drone's image",
    "as root": "changes the machine (sudo, system files)",
    "on Gradescope": "happens in Gradescope's web pages",
    "in the classroom": "needs the classroom's router and network",
    "with Java": "needs a Java development kit (javac, jar)",
    "with a display": "opens a window: needs a desktop's display",
}
HEAVY = "heavy"
HEAVY_REASON = "takes minutes or installs the project: run by the heavy test"
COMMAND_WORDS = {
    "pidrone",
    "./pidrone",
    "cd",
    "git",
    "python",
    "python3",
    "pip",
    "sudo",
    "echo",
    "docker",
    "ls",
    "i2cdetect",
    "for",
    "grep",
    "kill",
    "cat",
    ".",
    "source",
    "lcm-gen",
    "lcm-logger",
    "lcm-logplayer",
    "lcm-spy",
}
UNTIL_STOPPED = {"up", "dashboard", "foxglove", "watch", "run", "router", "record", "bridge"}
HOLD_S = 3.0  # the longest a started command is given to say it runs
SETTLE_S = 1.0  # then its first messages
RUNNING_LINE = "running on drone"
UP_READY_TIMEOUT_S = 45.0
# a stop can take long on a loaded machine (a fresh venv's first plot builds matplotlib's font
# cache after the Ctrl-C): one that never comes still fails
STOP_TIMEOUT_S = 60.0
COMMAND_TIMEOUT_S = 300.0
OUTPUT_TAIL = 3000

_FENCE = re.compile(r"^(\s*)(```|~~~)")
_HEADING = re.compile(r"^#{1,6} ")
_BLOCK_SKIP = re.compile(r"^<!--\s*not run here:\s*(.*?)\s*-->\s*$")
_DOC_RUN = re.compile(r"^<!--\s*doc-run:\s*(.*?)\s*-->\s*$")
_TRAILING_MARK = re.compile(r"\s#[^#\n]*\(([^()]*)\)\s*$")
_ASSIGNMENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*=")


class DocError(ValueError):
    """The document breaks the runner's conventions (an unknown marker, a bad ``doc-run``)."""


@dataclass
class DocLine:
    """One command of a document, as its reader would type it."""

    doc: str
    number: int  # the line of the document it starts on
    text: str  # continuation lines joined
    section: str  # the heading above it
    skip: str = ""  # a SKIP_REASONS key, or HEAVY
    start_in: str = ""  # a doc-run "in DIR" before its block
    block: int = 0  # which code block of the document it is in

    @property
    def bare(self) -> str:
        """The command without its ``# (REASON)`` marker."""
        return _TRAILING_MARK.sub("", self.text).strip()

    def __str__(self) -> str:
        return f"{self.doc}:{self.number}: {self.text}"


def _first_word(line: str) -> str:
    words = line.split()
    while words and _ASSIGNMENT.match(words[0]):
        words = words[1:]
    return words[0] if words else ""


def _join(lines: list[tuple[int, str]]) -> list[tuple[int, str]]:
    """Continuation lines (``\\``) and ``for ... done`` loops joined into one command each."""
    out: list[tuple[int, str]] = []
    pending: tuple[int, str] | None = None
    depth = 0
    for number, raw in lines:
        line = raw.strip()
        if pending is None:
            if not line or line.startswith("#"):
                continue
            pending = (number, line)
        else:
            joiner = " " if pending[1].endswith("\\") else "\n"
            pending = (pending[0], pending[1].removesuffix("\\").rstrip() + joiner + line)
        words = line.split("#")[0].split()
        depth += words.count("do") - words.count("done")
        depth += sum(w in ("do;", "then") for w in words) - words.count("done;")
        if not line.endswith("\\") and depth <= 0:
            out.append(pending)
            pending, depth = None, 0
    if pending is not None:
        out.append(pending)
    return out


def _mark_of(line: str) -> str:
    found = _TRAILING_MARK.search(line)
    if not found:
        return ""
    reason = found.group(1).strip()
    return reason if reason in SKIP_REASONS else f"?{reason}"


def doc_lines(path: Path) -> list[DocLine]:
    """The commands of a Markdown document, in order, with their markers."""
    text = path.read_text()
    lines = text.splitlines()
    found: list[DocLine] = []
    section = ""
    i = 0
    annotations: list[str] = []
    blocks: list[int] = []

    def take_block(block: list[tuple[int, str]]) -> None:
        skip, start_in = "", ""
        for note in annotations:
            blocked = _BLOCK_SKIP.match(note)
            doc_run = _DOC_RUN.match(note)
            if blocked:
                skip = blocked.group(1)
                if skip not in SKIP_REASONS:
                    raise DocError(f"{path.name}: unknown reason {skip!r} in {note}")
            elif doc_run:
                words = doc_run.group(1).split()
                if words == [HEAVY]:
                    skip = skip or HEAVY
                elif len(words) == 2 and words[0] == "in":
                    start_in = words[1]
                else:
                    raise DocError(f"{path.name}: cannot read {note}")
        commands = _join(block)
        if not commands or _first_word(commands[0][1]) not in COMMAND_WORDS:
            return
        blocks.append(commands[0][0])
        for number, command in commands:
            mark = _mark_of(command)
            if mark.startswith("?"):
                raise DocError(
                    f"{path.name}:{number}: unknown marker ({mark[1:]}): "
                    f"one of {list(SKIP_REASONS)}"
                )
            found.append(
                DocLine(path.name, number, command, section, mark or skip, start_in, len(blocks))
            )

    while i < len(lines):
        line = lines[i]
        fence = _FENCE.match(line)
        if fence:
            indent, marker = len(fence.group(1)), fence.group(2)
            block = []
            i += 1
            while i < len(lines) and not lines[i].strip().startswith(marker):
                block.append((i + 1, lines[i][indent:]))
                i += 1
            take_block(block)
            annotations = []
        elif line.startswith("    ") and (i == 0 or not lines[i - 1].strip()):
            block = []
            while i < len(lines) and (lines[i].startswith("    ") or not lines[i].strip()):
                block.append((i + 1, lines[i][4:]))
                i += 1
            take_block(block)
            annotations = []
            continue
        elif _HEADING.match(line):
            section = line.lstrip("#").strip()
            annotations = []
        elif _BLOCK_SKIP.match(line.strip()) or _DOC_RUN.match(line.strip()):
            annotations.append(line.strip())
        elif line.strip():
            annotations = []
        i += 1
    return found


# -- running -------------------------------------------------------------------------------
def _argv(command: str) -> list[str]:
    try:
        words = shlex.split(command, comments=True)
    except ValueError:
        return []
    while words and _ASSIGNMENT.match(words[0]):
        words = words[1:]
    return words


def until_stopped(command: str) -> str:
    """The kind of a command that runs until Ctrl-C (``up``, ``run simulator``, ...), or ''
    (of the last command of an ``&&`` chain)."""
    command = re.split(r"\s&&\s", command)[-1]
    if command.rstrip().endswith("&") and not command.rstrip().endswith("&&"):
        command = command.rstrip()[:-1]
        words = _argv(command)
        return " ".join(words[:3]) or "background"
    words = _argv(command)
    if len(words) < 2 or words[0] not in ("pidrone", "./pidrone"):
        return ""
    sub = words[1]
    if any(w in ("-h", "--help", "--version") for w in words):
        return ""
    if sub in UNTIL_STOPPED:
        return f"{sub} {words[2]}" if sub == "run" and len(words) > 2 else sub
    if sub == "echo" and not {"-n", "--count"} & set(words):
        return sub
    if sub == "sim-fc" and "--seconds" not in words:
        return sub
    if sub == "hz" and not {"--count", "--seconds"} & set(words):
        return sub
    if sub == "play" and "--loop" in words:
        return sub
    return ""


@dataclass
class Ran:
    """A command that ran, and how it went."""

    line: DocLine
    command: str  # as run: placeholders filled in, ./pidrone as pidrone
    cwd: str
    status: int | None = None
    output: str = ""
    seconds: float = 0.0
    failure: str = ""


@dataclass
class _Running:
    ran: Ran
    kind: str
    popen: subprocess.Popen
    log: Path
    started: float
    terminal: Terminal | None = None  # a foreground command's terminal; None: a job (`&`)

    def output(self) -> str:
        if self.terminal is not None:
            return self.terminal.text()
        return self.log.read_text(errors="replace")


@dataclass
class DocRun:
    """What a run of a document did: the commands it ran and the lines it skipped."""

    doc: str
    ran: list[Ran] = field(default_factory=list)
    skipped: list[tuple[DocLine, str]] = field(default_factory=list)

    known: dict[str, str] = field(default_factory=dict)  # line text -> a bug filed elsewhere

    def known_bug(self, ran: Ran) -> str:
        return next((why for text, why in self.known.items() if text in ran.line.text), "")

    @property
    def failures(self) -> list[Ran]:
        """The commands that failed, but for the known bugs' (listed by the test, with the
        bug they show: a test that fails for someone else's bug would stop everyone)."""
        return [r for r in self.ran if r.failure and not self.known_bug(r)]

    @property
    def known_failures(self) -> list[Ran]:
        return [r for r in self.ran if r.failure and self.known_bug(r)]

    def skipped_lines(self) -> list[str]:
        return [
            f"{line.number}: {line.text.splitlines()[0]}  [{why}]" for line, why in self.skipped
        ]

    def report(self) -> str:
        lines = [f"{self.doc}: {len(self.ran)} commands ran, {len(self.skipped)} skipped"]
        for r in self.ran:
            lines.append(f"  ran  {r.line.number}: {r.command.splitlines()[0]} ({r.seconds:.1f} s)")
        for line, why in self.skipped:
            lines.append(f"  skip {line.number}: {line.text.splitlines()[0]}  [{why}]")
        for r in self.known_failures:
            lines.append(f"  KNOWN BUG {r.line.number}: {r.failure} ({self.known_bug(r)})")
        for r in self.ran:
            if self.known_bug(r) and not r.failure:
                lines.append(f"  fixed? {r.line.number} passes: drop it from the test's known bugs")
        return "\n".join(lines)

    def failure_report(self) -> str:
        parts = []
        for r in self.failures:
            parts.append(
                f"{self.doc}:{r.line.number} (in {r.cwd}): {r.command}\n  {r.failure}\n"
                f"--- output ---\n{r.output[-OUTPUT_TAIL:]}"
            )
        return "\n\n".join(parts)


class DocRunner:
    """Runs documents' commands in a tree laid out like the reader's.

    ``root`` is where relative ``doc-run: in`` folders start; ``start`` is where the reader
    stands when the document begins; ``env`` is the reader's environment (``HOME`` included);
    ``placeholders`` fill in what the reader would type instead of a placeholder
    (``IR_VARIANCE_ESTIMATE``); ``heavy`` runs the blocks marked heavy too.
    """

    def __init__(
        self,
        root: Path,
        start: Path,
        env: dict[str, str],
        placeholders: dict[str, str] | None = None,
        heavy: bool = False,
    ) -> None:
        self.root = root
        self.env = dict(env)
        self.env.setdefault("OLDPWD", str(start))
        self.cwd = str(start)
        self.placeholders = placeholders or {}
        self.heavy = heavy
        self.scratch = root / ".doc-run"
        self.scratch.mkdir(parents=True, exist_ok=True)
        self._count = 0
        self._running: list[_Running] = []

    # -- one document --
    def run(
        self, path: Path, only_sections: tuple[str, ...] = (), known: dict[str, str] | None = None
    ) -> DocRun:
        """Run ``path``'s commands (those of ``only_sections``, headings' beginnings, if
        given); ``known`` maps a line's text to a bug filed elsewhere that makes it fail."""
        result = DocRun(path.name, known=dict(known or {}))
        block, entered = None, -1
        try:
            for line in doc_lines(path):
                if only_sections and not line.section.startswith(only_sections):
                    continue
                if line.block != block and not line.skip:
                    # a block of commands that end by themselves: the reader stopped the
                    # ones running beside them; a block that starts one more keeps them
                    block = line.block
                    if not until_stopped(self._command(line)):
                        self.stop_all(result)
                if line.start_in and line.block != entered:
                    self.cwd = str(self._folder(line.start_in))
                entered = line.block
                if line.skip == HEAVY and not self.heavy:
                    result.skipped.append((line, HEAVY_REASON))
                    continue
                if line.skip and line.skip != HEAVY:
                    result.skipped.append((line, SKIP_REASONS[line.skip]))
                    continue
                self._one(line, result)
        finally:
            self.stop_all(result)
        return result

    def _folder(self, where: str) -> Path:
        if where.startswith("~/"):
            return Path(self.env["HOME"]) / where[2:]
        return self.root / where

    def _command(self, line: DocLine) -> str:
        command = _TRAILING_MARK.sub("", line.text)
        for old, new in self.placeholders.items():
            command = command.replace(old, new)
        return re.sub(r"(^|&& |; |\n)\./pidrone\b", r"\1pidrone", command)

    def _one(self, line: DocLine, result: DocRun) -> None:
        command = self._command(line)
        # a leading `cd DIR &&` moves the reader's shell, as it does in a terminal
        head, _, rest = command.partition(" && ")
        if until_stopped(command) and rest and _argv(head)[:1] == ["cd"]:
            self._shell(line, head, result)
            command = rest
        kind = until_stopped(command)
        jobs = [r for r in self._running if r.ran.line.text.rstrip().endswith("&")]
        if re.fullmatch(r"kill %[1-9]", command.strip()):
            # the reader's shell's job: the background commands (`... &`) in their order
            number = int(command.strip()[-1])
            if number > len(jobs):
                result.ran.append(Ran(line, command, self.cwd, 1, failure=f"no job %{number}"))
            else:
                self._stop(jobs[number - 1], result)
                result.ran.append(Ran(line, command, self.cwd, 0))
        elif kind:
            self._start(line, command, kind, result)
        else:
            self._shell(line, command, result)

    def _next_files(self) -> tuple[Path, Path, Path]:
        self._count += 1
        base = self.scratch / f"{self._count:03d}"
        return base.with_suffix(".log"), base.with_suffix(".env"), base.with_suffix(".pwd")

    def _shell(self, line: DocLine, command: str, result: DocRun) -> None:
        """Run one command to its end in the reader's shell state, and keep the state it
        leaves (folder, environment)."""
        log, env_file, pwd_file = self._next_files()
        script = (
            f"{command}\n__doc_status=$?\n"
            f"env -0 > {shlex.quote(str(env_file))}\n"
            f"pwd > {shlex.quote(str(pwd_file))}\n"
            "exit $__doc_status\n"
        )
        ran = Ran(line, command, self.cwd)
        began = time.monotonic()
        with log.open("wb") as out:
            try:
                done = subprocess.run(
                    ["bash", "-c", script],
                    cwd=self.cwd,
                    env=self.env,
                    stdin=subprocess.DEVNULL,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    timeout=COMMAND_TIMEOUT_S,
                    check=False,
                )
                ran.status = done.returncode
            except subprocess.TimeoutExpired:
                ran.failure = f"still running after {COMMAND_TIMEOUT_S:g} s"
        ran.seconds = time.monotonic() - began
        ran.output = log.read_text(errors="replace")
        if not ran.failure and ran.status != 0:
            ran.failure = f"exit status {ran.status}"
        if env_file.is_file() and pwd_file.is_file():
            pairs = [p.split("=", 1) for p in env_file.read_text().split("\0") if "=" in p]
            self.env = {k: v for k, v in pairs if not k.startswith("__doc") and k != "_"}
            self.cwd = pwd_file.read_text().strip() or self.cwd
        result.ran.append(ran)

    def _start(self, line: DocLine, command: str, kind: str, result: DocRun) -> None:
        """Start a command that runs until Ctrl-C, in a process group of its own."""
        for running in [r for r in self._running if r.kind == kind]:
            self._stop(running, result)
        command = command.rstrip()
        background = command.endswith("&") and not command.endswith("&&")
        log, _, _ = self._next_files()
        ran = Ran(line, command, self.cwd)
        if background:
            # a job of the reader's shell: no terminal of its own, stopped with a signal
            with log.open("wb") as out:
                popen = subprocess.Popen(
                    ["bash", "-c", command[:-1].rstrip()],
                    cwd=self.cwd,
                    env=self.env,
                    stdin=subprocess.DEVNULL,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                )
            running = _Running(ran, kind, popen, log, time.monotonic())
        else:
            # in the foreground of a terminal of its own, where Ctrl-C is the kernel's SIGINT
            # to the whole foreground process group, as on the reader's keyboard
            terminal = Terminal(["bash", "-c", command], self.env, cwd=Path(self.cwd))
            running = _Running(ran, kind, terminal.popen, log, time.monotonic(), terminal)
        self._running.append(running)
        # Wait as the reader does: until it says it runs (or HOLD_S for one that never says),
        # then a moment for its first messages.
        ready = _up_ready if kind == "up" else _says_it_runs
        deadline = time.monotonic() + (UP_READY_TIMEOUT_S if kind == "up" else HOLD_S)
        while time.monotonic() < deadline and running.popen.poll() is None:
            if ready(running.output()):
                time.sleep(SETTLE_S)
                break
            time.sleep(0.1)

    def _stop(self, running: _Running, result: DocRun) -> None:
        """Ctrl-C to a command's process group; it must have been running, and stop cleanly."""
        self._running.remove(running)
        ran, popen = running.ran, running.popen
        bounded = "&" in ran.line.text and not until_stopped(ran.command)
        exited_by_itself = popen.poll() is not None
        if not exited_by_itself:
            if running.terminal is not None:
                running.terminal.ctrl_c()
            else:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(popen.pid, signal.SIGINT)
            try:
                popen.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                ran.failure = f"did not stop within {STOP_TIMEOUT_S:g} s of Ctrl-C"
        with contextlib.suppress(ProcessLookupError):
            os.killpg(popen.pid, signal.SIGKILL)
        popen.wait()
        ran.status = popen.returncode
        ran.seconds = time.monotonic() - running.started
        if running.terminal is not None:
            with contextlib.suppress(Exception):
                running.terminal.wait_exit(5.0)  # the terminal's last output read
            running.terminal.close()
        ran.output = running.output()
        if not ran.failure:
            ran.failure = self._stop_failure(ran, exited_by_itself, bounded)
        result.ran.append(ran)

    @staticmethod
    def _stop_failure(ran: Ran, exited_by_itself: bool, bounded: bool) -> str:
        if exited_by_itself and not (bounded and ran.status == 0):
            return f"exited by itself with status {ran.status} before it was stopped"
        if ran.status not in (0, 130, -signal.SIGINT):
            return f"exit status {ran.status} after Ctrl-C"
        if "Traceback (most recent call last)" in ran.output:
            return "a traceback in its output"
        return ""

    def stop_all(self, result: DocRun) -> None:
        for running in reversed(list(self._running)):
            self._stop(running, result)


def _says_it_runs(log: str) -> bool:
    """Whether a service or tool has said it runs: the runner's line, or the dashboard's
    address."""
    return RUNNING_LINE in log or "dashboard on http" in log


def _up_ready(log: str) -> bool:
    """Whether every service ``pidrone up`` started says it runs (the dashboard: its address),
    as a reader sees before pressing Ctrl-C."""
    planned = re.search(r"drone '[^']*': (.*?)\. Ctrl-C stops them all", log)
    if not planned:
        return False
    services = [name.strip() for name in planned.group(1).split(",")]
    running = set(re.findall(r": (\w+) running on drone", log))
    dashboard_up = "dashboard on http" in log
    return all(name in running or (name == "dashboard" and dashboard_up) for name in services)


def reader_env(home: Path, venv_bin: Path, base: dict[str, str]) -> dict[str, str]:
    """A reader's environment: their own HOME, the project's venv first on PATH (its
    ``pidrone`` and ``python``), no display, and this test's Zenoh rendezvous and drone name
    from ``base``."""
    keep = ("PIDRONE_RENDEZVOUS", "PIDRONE_DRONE", "PIDRONE_CACHE", "LANG", "LC_ALL", "TMPDIR")
    env = {k: base[k] for k in keep if k in base}
    env.update(
        HOME=str(home),
        PATH=f"{venv_bin}:/usr/local/bin:/usr/bin:/bin",
        MPLBACKEND="Agg",
        PYTHONUNBUFFERED="1",
        PYTHONDONTWRITEBYTECODE="",
        GIT_AUTHOR_NAME="A Reader",
        GIT_AUTHOR_EMAIL="reader@example.invalid",
        GIT_COMMITTER_NAME="A Reader",
        GIT_COMMITTER_EMAIL="reader@example.invalid",
        COLUMNS="100",
        TERM="dumb",
    )
    return env


@contextlib.contextmanager
def fixed_ports() -> Iterator[None]:
    """Hold the lock of the ports the documents name (the dashboard's 8765, the simulated
    flight controller's 14551): one document run at a time uses them."""
    import fcntl
    import tempfile

    path = Path(tempfile.gettempdir()) / "pidrone-doc-ports.lock"
    with path.open("w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


# -- the readers' trees -------------------------------------------------------------------------
def git(cwd: Path, *args: str, env: dict[str, str] | None = None) -> str:
    done = subprocess.run(
        ["git", *args], cwd=cwd, env=env, capture_output=True, text=True, check=True, timeout=120
    )
    return done.stdout


def course_checkout(project: Path, dest: Path) -> Path:
    """A fresh clone of the project's HEAD, as a TA's or a roboticist's checkout."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    git(dest.parent, "clone", "--quiet", str(project), str(dest))
    return dest


def committed_repo(folder: Path, message: str, date: str = "") -> Path:
    """``folder`` as a git repository with one commit (dated ``date``, ISO 8601, if given)."""
    env = {
        **os.environ,
        "GIT_AUTHOR_NAME": "A Student",
        "GIT_AUTHOR_EMAIL": "student@example.invalid",
        "GIT_COMMITTER_NAME": "A Student",
        "GIT_COMMITTER_EMAIL": "student@example.invalid",
    }
    if date:
        env |= {"GIT_AUTHOR_DATE": date, "GIT_COMMITTER_DATE": date}
    if not (folder / ".git").is_dir():
        git(folder, "init", "--quiet", "--initial-branch=main", env=env)
    git(folder, "add", "--all", env=env)
    git(folder, "commit", "--quiet", "--allow-empty", "-m", message, env=env)
    return folder


def relative_links(text: str) -> list[str]:
    """The targets of a Markdown text's links to files beside it (no URL, no bare anchor),
    without their anchors."""
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    return [
        t.split("#")[0] for t in targets if not re.match(r"^[a-z]+:", t) and not t.startswith("#")
    ]
