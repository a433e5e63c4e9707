"""CLI start-up: what ``pidrone --help`` and ``pidrone echo --help`` cost beyond Python and Zenoh.

Each command runs as a fresh process, ``--runs`` times after one unmeasured warm-up (so every
file is in the page cache and its bytecode compiled), its output thrown away. The children keep
their bytecode in a private temporary folder (``PYTHONPYCACHEPREFIX``), as an installed command
keeps it in ``__pycache__``: with ``PYTHONDONTWRITEBYTECODE`` set, as on some build machines,
every start would compile each pidrone module again (``--as-is`` measures that instead).
Reported: the median wall time and the median CPU time (user + system of the child, which a
busy machine disturbs less than the wall clock).

**Baseline:** ``python -c "import zenoh"`` from the same interpreter in the same run: the
interpreter, its site packages and the transport, which every pidrone command pays anyway. The
goal is a ratio of at most 4 for both commands.

    .venv/bin/python bench/cli_startup.py [--runs 5] [--as-is]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import tempfile
import time
from dataclasses import dataclass

import benchlib
from benchlib import Figure

BASELINE = "python -c 'import zenoh'"
TARGET_RATIO = 4.0


def measure(argv: list[str], runs: int, env: dict[str, str] | None = None) -> tuple[float, float]:
    """Median wall and median CPU seconds of ``runs`` runs of ``argv`` (after a warm-up)."""
    walls, cpus = [], []
    for i in range(runs + 1):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, cwd=benchlib.ROOT, env=env)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if i:
            walls.append(wall)
            cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(walls), statistics.median(cpus)


@dataclass
class Result:
    runs: int
    rows: list[tuple[str, float, float]]  # (command, wall s, CPU s); the baseline first
    bytecode: str  # where the children's bytecode came from

    @property
    def figures(self) -> list[Figure]:
        _, base_wall, base_cpu = self.rows[0]
        out = []
        for name, wall, cpu in self.rows[1:]:
            out.append(Figure(f"{name} (wall)", wall * 1e3, base_wall * 1e3, "ms", BASELINE))
            out.append(Figure(f"{name} (CPU)", cpu * 1e3, base_cpu * 1e3, "ms", BASELINE))
        return out

    def lines(self) -> list[str]:
        out = [f"## cli_startup: median of {self.runs} runs each, after a warm-up; {self.bytecode}"]
        out += [
            f"  {name:<26} wall {wall * 1e3:7.1f} ms   CPU {cpu * 1e3:7.1f} ms"
            for name, wall, cpu in self.rows
        ]
        out += [f"  {f.line()}" for f in self.figures]
        out.append(f"  goal: at most {TARGET_RATIO:g}x the baseline")
        return out


def run(runs: int = 5, as_is: bool = False) -> Result:
    pidrone = benchlib.pidrone_argv()
    commands = [
        (BASELINE, [benchlib.PYTHON, "-c", "import zenoh"]),
        ("pidrone --help", [*pidrone, "--help"]),
        ("pidrone echo --help", [*pidrone, "echo", "--help"]),
    ]
    if as_is:
        compiled = "from source" if os.environ.get("PYTHONDONTWRITEBYTECODE") else "as cached"
        rows = [(name, *measure(argv, runs)) for name, argv in commands]
        return Result(runs, rows, f"bytecode {compiled} (the environment as it is)")
    with tempfile.TemporaryDirectory(prefix="pidrone-pycache-") as cache:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = cache
        rows = [(name, *measure(argv, runs, env)) for name, argv in commands]
    return Result(runs, rows, "bytecode cached in a private folder")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=5, help="measured runs of each command")
    parser.add_argument(
        "--as-is", action="store_true", help="keep the environment's bytecode settings"
    )
    args = parser.parse_args()
    print("\n".join(benchlib.machine()))
    print("\n".join(run(args.runs, args.as_is).lines()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
