"""Run every benchmark, print what each measured, and write ``bench/results.md``.

Each figure is a ratio against a baseline measured in the same run on the same machine, so the
figures compare across machines better than absolute times do. Nothing here asserts a time:
a benchmark that fails is reported as failed and the others still run.

    .venv/bin/python bench/run_all.py          (or: make bench)
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import shlex
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import benchlib
import classroom
import cli_startup
import dashboard
import grade_speed
import imu_rate
import latency
import replay_speed
import service_ready
import ukf7d
from benchlib import Figure

RESULTS = benchlib.BENCH_DIR / "results.md"
STEP_FIGURE = "per-step cost, bare FilterPy UKF"  # replay_speed's


@dataclass
class Outcome:
    name: str
    seconds: float
    figures: list[Figure] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)
    error: str | None = None


def command_line() -> str:
    """The command that made this run, with paths relative to the checkout."""
    exe = Path(sys.executable)
    try:
        exe_text = str(exe.relative_to(benchlib.ROOT))
    except ValueError:
        exe_text = str(exe)
    script = Path(sys.argv[0]).resolve()
    try:
        script_text = str(script.relative_to(benchlib.ROOT))
    except ValueError:
        script_text = sys.argv[0]
    return shlex.join([exe_text, script_text, *sys.argv[1:]])


def attempt(name: str, fn: Callable[[], object]) -> Outcome:
    """Run one benchmark; print its block as soon as it is done."""
    print(f"running {name} ...", flush=True)
    t0 = time.perf_counter()
    try:
        result = fn()
    except Exception as exc:
        outcome = Outcome(name, time.perf_counter() - t0, error=f"{type(exc).__name__}: {exc}")
        traceback.print_exc()
        print(f"## {name}: FAILED ({outcome.error})\n", flush=True)
        return outcome
    outcome = Outcome(
        name,
        time.perf_counter() - t0,
        list(result.figures),  # type: ignore[attr-defined]
        list(result.lines()),  # type: ignore[attr-defined]
    )
    print("\n".join(outcome.lines), f"  ({outcome.seconds:.1f} s)\n", sep="\n", flush=True)
    return outcome


def step_cost(outcomes: list[Outcome]) -> str:
    """What a bare FilterPy step costs on this machine: the figures of a machine where it is
    cheap weigh the fixed per-message costs more, so every results file says which kind it is."""
    steps = [f for o in outcomes for f in o.figures if f.name == STEP_FIGURE]
    if not steps:
        return "a bare FilterPy UKF step: not measured (replay_speed failed)"
    return (
        f"a bare FilterPy UKF step here: {steps[0].value:.0f} µs (the figures' machine kind: "
        "under 100 µs the replay's and the grader's fixed costs weigh more)"
    )


def write_results(
    path: Path, outcomes: list[Outcome], started: dt.datetime, total_s: float, host: list[str]
) -> None:
    lines = [
        "# Benchmark results",
        "",
        f"- date: {started.isoformat(timespec='seconds')}",
        f"- command: `{command_line()}` (run from the checkout root), {total_s:.0f} s in all",
        *[f"- {line}" for line in host],
        f"- load average at the end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}",
        f"- {step_cost(outcomes)}",
        "",
        "## Figures",
        "",
        "Each ratio is value / baseline, both measured in this run.",
        "",
    ]
    for outcome in outcomes:
        if outcome.error:
            lines.append(f"- {outcome.name}: FAILED ({outcome.error})")
        lines += [f"- {figure.line()}" for figure in outcome.figures]
    lines += ["", "## Details", ""]
    for outcome in outcomes:
        body = outcome.lines or [f"## {outcome.name}: FAILED ({outcome.error})"]
        lines += ["```text", *body, f"  ({outcome.seconds:.1f} s)", "```", ""]
    # classroom.py's section (its figures take minutes to make, and are not made here) stays.
    kept = classroom.section(path.read_text()) if path.exists() else None
    path.write_text("\n".join([*lines, kept, ""] if kept else lines))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=2000, help="latency samples per side")
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds per IMU rate")
    parser.add_argument("--repeats", type=int, default=7, help="replay repeats (best of)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="where to write results.md")
    args = parser.parse_args()

    started = dt.datetime.now().astimezone()
    t0 = time.perf_counter()
    # Once, before anything runs: the load average is the one at the start.
    host = benchlib.machine()
    print("\n".join(host), "", sep="\n", flush=True)
    outcomes = [
        attempt("cli_startup", cli_startup.run),
        attempt("service_ready", service_ready.run),
        attempt("latency", lambda: latency.run(samples=args.samples)),
        attempt("imu_rate", lambda: imu_rate.run(seconds=args.seconds)),
        attempt("replay_speed", lambda: replay_speed.run(repeats=args.repeats)),
        attempt("ukf7d", lambda: ukf7d.run(repeats=3, seeds=1)),  # by hand: --seeds 3
        attempt("grade_speed", grade_speed.run),
        attempt("dashboard", lambda: dashboard.run(seconds=8.0, loaded_rates=(1000.0,))),
    ]
    total_s = time.perf_counter() - t0
    write_results(args.out, outcomes, started, total_s, host)
    print("figures:")
    for outcome in outcomes:
        if outcome.error:
            print(f"  {outcome.name}: FAILED ({outcome.error})")
        for figure in outcome.figures:
            print(f"  {figure.line()}")
    print(f"\nwrote {args.out} ({total_s:.0f} s in all)")
    return 1 if any(o.error for o in outcomes) else 0


if __name__ == "__main__":
    raise SystemExit(main())
