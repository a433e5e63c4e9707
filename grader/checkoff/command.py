"""``pidrone checkoff``: judge a student's filter on a real flight, with no ground truth.

    pidrone checkoff --student REPO --log flight.lcmlog --out checkoff/
    pidrone checkoff --student REPO --log imu.lcmlog --log-without-imu ir-only.lcmlog --out co/
    pidrone checkoff --student REPO --live --seconds 30 --drone D --out checkoff/

The flight is a recording (``pidrone record`` on the drone, ``pidrone log import`` of a
flight controller's log, or a simulated flight). The student's filter is replayed over its
range and IMU readings in the sandbox, as a grade replays a scenario; the reference filter and
the EMA are replayed beside it. With ``--live`` it listens instead, for ``--seconds``, beside
``pidrone up --student ... --others ukf2d ema ...`` running on the drone (or the simulator).
It is judged by its own innovations (the mean NIS within its χ² band, 95 % of single values
under the bound), by how near it stays to the reference, and by whether it keeps publishing,
keeps up and moves with the readings.

Writes ``checkoff.json`` (``passed`` and ``criteria``: ``{name, value, bound, comparison,
passed}`` each), ``checkoff.html`` with the figures inline, ``height_readings.png`` (the
Written 2.3 figure), ``nis.png`` and, with ``--log-without-imu``, ``with_without_imu.png``.
Exit status: 0 passed, 1 not passed, 2 bad input (one line says why).

With ``--roster roster.csv --student-id ID`` the check-off (its time, verdict, flight and
report) is added to ``checkoffs.csv`` beside the roster; ``pidrone grade batch --roster
roster.csv`` puts each student's latest one in the gradebook.
"""

from __future__ import annotations

import argparse
import base64
import json
import sys
from pathlib import Path

from pidrone.grader.checkoff import figures
from pidrone.grader.checkoff.judge import Criterion, criteria, nis_of
from pidrone.grader.checkoff.live import listen
from pidrone.grader.checkoff.runs import FilterRun, Flight, reference_runs, student_run
from pidrone.grader.classroom import checkoffs
from pidrone.grader.classroom.roster import RosterError
from pidrone.grader.reports.report import TEMPLATES
from pidrone.grader.submission import located
from pidrone.interfaces.eventlog import EventLogError
from pidrone.interfaces.keys import STUDENT_ESTIMATOR
from pidrone.interfaces.transport_options import options_from_args
from pidrone.interfaces.zenoh_node import ZenohNode
from pidrone.services.student import DEFAULT_STUDENT_FILE

EXIT_PASSED, EXIT_NOT_PASSED, EXIT_BAD_INPUT = 0, 1, 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--student",
        type=Path,
        required=True,
        metavar="PATH",
        help=f"the student's repository (holding {DEFAULT_STUDENT_FILE}) or that file",
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--log",
        type=Path,
        metavar="LOG",
        help="the flight: an LCM log from pidrone record or pidrone log import",
    )
    source.add_argument(
        "--live",
        action="store_true",
        help="listen on the bus instead, beside pidrone up --student ... --others ukf2d ...",
    )
    parser.add_argument(
        "--seconds",
        type=float,
        default=30.0,
        metavar="S",
        help="how long --live listens (default 30)",
    )
    parser.add_argument(
        "--reference",
        choices=["ukf2d"],
        default="ukf2d",
        help="the filter the student's is compared with (default ukf2d)",
    )
    parser.add_argument(
        "--log-without-imu",
        type=Path,
        metavar="LOG2",
        help="a second flight, replayed on its range readings only: the with/without IMU figure",
    )
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="where the report and figures go"
    )
    parser.add_argument(
        "--roster",
        type=Path,
        metavar="CSV",
        help="the classroom's roster: the check-off is added to checkoffs.csv beside it, which "
        "pidrone grade batch --roster merges into the gradebook (needs --student-id)",
    )
    parser.add_argument(
        "--student-id",
        metavar="ID",
        help="who was checked off: the roster's student, GitHub user name or identifier",
    )


def checkoff_main(args: argparse.Namespace) -> int:
    if args.live and args.log_without_imu:
        print("error: --log-without-imu needs --log (a second recorded flight)", file=sys.stderr)
        return EXIT_BAD_INPUT
    if (args.roster is None) != (args.student_id is None):
        print("error: --roster and --student-id go together", file=sys.stderr)
        return EXIT_BAD_INPUT
    entry = None
    if args.roster is not None:
        try:
            entry = checkoffs.roster_student(args.roster, args.student_id)
        except RosterError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    if args.live and not args.seconds > 0:
        print(f"error: --seconds must be positive, not {args.seconds:g}", file=sys.stderr)
        return EXIT_BAD_INPUT
    with located(args.student.resolve()) as where:
        if not where.found:
            print(f"error: {DEFAULT_STUDENT_FILE} not found in {args.student}", file=sys.stderr)
            return EXIT_BAD_INPUT
        judged = _judge_live(args) if args.live else _judge_log(args, where.folder)
    if judged is None:
        return EXIT_BAD_INPUT
    student, reference, ema, flight, extra = judged
    verdict = criteria(student, reference, flight)
    passed = all(c.passed for c in verdict) and not student.error
    page = write_outputs(args.out, flight, student, reference, ema, verdict, passed, *extra)
    for line in summary_lines(verdict, student, passed):
        print(line)
    print(f"report: {page}", file=sys.stderr)
    if entry is not None:
        flight_name = str(args.log) if args.log else flight.path.name
        kept = checkoffs.record(args.roster, entry, passed, flight_name, page.resolve())
        print(f"recorded for {entry.student} in {kept}", file=sys.stderr)
    return EXIT_PASSED if passed else EXIT_NOT_PASSED


Judged = tuple[FilterRun, FilterRun, FilterRun, Flight, tuple[Flight | None, FilterRun | None]]


def _judge_log(args: argparse.Namespace, folder: Path) -> Judged | None:
    """The student's filter replayed in the sandbox over the log (and the second log's range
    readings), the reference and the EMA here; None after saying why the input is bad."""
    try:
        flight = Flight.read(args.log)
        without = (
            Flight.read(args.log_without_imu, without_imu=True) if args.log_without_imu else None
        )
    except (EventLogError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None
    print(f"checkoff: replaying {args.log.name} through your filter ...", file=sys.stderr)
    student = student_run(folder, flight, STUDENT_ESTIMATOR)
    alone = student_run(folder, without, STUDENT_ESTIMATOR) if without else None
    reference, ema = reference_runs(flight, args.reference)
    return student, reference, ema, flight, (without, alone)


def _judge_live(args: argparse.Namespace) -> Judged | None:
    """What the bus carries of the running filters for ``--seconds``; None if nothing came."""
    node = ZenohNode("checkoff", drone=args.drone, transport=options_from_args(args))
    with node:
        print(
            f"checkoff: listening {args.seconds:g} s on drone {node.drone!r} for "
            f"{STUDENT_ESTIMATOR} and {args.reference} ...",
            file=sys.stderr,
        )
        runs, flight = listen(
            node,
            STUDENT_ESTIMATOR,
            args.reference,
            args.seconds,
            lambda line: print(line, file=sys.stderr),
        )
    if not flight.readings or not runs[STUDENT_ESTIMATOR].states:
        print(
            f"error: heard {len(flight.readings)} range readings and "
            f"{len(runs[STUDENT_ESTIMATOR].states)} estimates of {STUDENT_ESTIMATOR} on drone "
            f"{args.drone!r} in {args.seconds:g} s: is pidrone up --student ... running there?",
            file=sys.stderr,
        )
        return None
    return runs[STUDENT_ESTIMATOR], runs[args.reference], runs["ema"], flight, (None, None)


def summary_lines(judged: list[Criterion], student: FilterRun, passed: bool) -> list[str]:
    lines = [
        f"{'PASS' if c.passed else 'FAIL'}  {c.name}: {_shown(c.value)} ({_bound(c)})"
        for c in judged
    ]
    if student.error:
        lines.append(f"FAIL  your filter raised: {student.error}")
    lines.append("check-off passed" if passed else "check-off not passed")
    return lines


def _shown(value: float | None) -> str:
    return "none" if value is None else f"{value:.4g}"


def _bound(c: Criterion) -> str:
    if isinstance(c.bound, list):
        return f"within {c.bound[0]:.4g} to {c.bound[1]:.4g}"
    return f"{'at least' if c.comparison == 'at_least' else 'at most'} {c.bound:.4g}"


def write_outputs(
    out: Path,
    flight: Flight,
    student: FilterRun,
    reference: FilterRun,
    ema: FilterRun,
    judged: list[Criterion],
    passed: bool,
    without: Flight | None,
    alone: FilterRun | None,
) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    drawn = {
        "height_readings.png": figures.height_readings(student, reference, ema, flight),
        "nis.png": figures.nis_over_time(student, reference, flight),
    }
    if without is not None and alone is not None:
        drawn["with_without_imu.png"] = figures.with_and_without_imu(
            student, flight, alone, without
        )
    for name, png in drawn.items():
        (out / name).write_bytes(png)
    nis = nis_of(student)
    report = {
        "passed": passed,
        "flight": str(flight.path),
        "student": student.name,
        "reference": reference.name,
        "error": student.error,
        "updates": nis.count,
        "nis_verdict": nis.verdict,
        "criteria": [c.as_json() for c in judged],
        "figures": sorted(drawn),
    }
    (out / "checkoff.json").write_text(json.dumps(report, indent=2) + "\n")
    page = TEMPLATES.get_template("checkoff.html.j2").render(
        report=report,
        criteria=judged,
        shown=_shown,
        bound=_bound,
        figures={name: base64.b64encode(png).decode("ascii") for name, png in drawn.items()},
    )
    (out / "checkoff.html").write_text(page)
    return out / "checkoff.html"
