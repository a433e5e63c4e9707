"""The `pidrone` command line: every --help teaches, the offline commands keep their formats,
nothing heavy is imported before a command needs it, and a mistyped word gets a suggestion."""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import json
import subprocess
import sys
from pathlib import Path

import pytest

from pidrone.interfaces import codec, encode, range_t
from pidrone.interfaces.eventlog import Event, EventLogWriter
from pidrone.interfaces.keys import absolute_key
from pidrone.services.recorder import parse_remap, play_plan
from pidrone.services.runner import SERVICES
from pidrone.services.student import DEFAULT_STUDENT_FILE
from pidrone.services.tools import cli, command_table, launch_plan
from pidrone.services.tools.topics import Arrivals, topic_table

REPO = Path(__file__).resolve().parents[2]

SUMMARY_ROWS = {"rmse", "coverage_1sigma", "count"}


def pidrone(*argv: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", *argv],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize(
    "argv",
    [[], ["demo"], ["simulate"], ["replay"], ["up"], ["record"], ["play"], ["echo"], ["run"]]
    + [["run", name] for name in SERVICES]
    + [
        ["watch"],
        ["classroom"],
        ["router"],
        ["doctor"],
        ["grade"],
        ["grade", "batch"],
        ["grade", "gradescope-bundle"],
        ["grade", "redteam"],
        ["hz"],
        ["topic", "list"],
        ["log", "info"],
    ],
)
def test_every_command_has_help(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*argv, "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert "usage: pidrone" in text and len(text) > 200
    if argv in (["hz"], ["topic", "list"], ["log", "info"], ["echo"], ["play"], ["record"]):
        assert f"examples:\n  pidrone {' '.join(argv)} " in text, "the help teaches by example"


def test_simulate_then_replay_writes_the_summary_format(tmp_path: Path) -> None:
    log = tmp_path / "s.lcmlog"
    made = pidrone(
        "simulate",
        "--profile",
        "step",
        "--duration",
        "8",
        "--seed",
        "2",
        "--out",
        str(log),
        "--drone",
        "cli",
    )
    assert made.returncode == 0, made.stderr
    assert "wrote" in made.stdout
    again = pidrone("simulate", "--duration", "1", "--out", str(log))
    assert again.returncode == 2 and "exists" in again.stderr, "never overwrite silently"
    summary = tmp_path / "s.json"
    plot = tmp_path / "s.png"
    run = pidrone("replay", str(log), "--summary", str(summary), "--plot", str(plot))
    assert run.returncode == 0, run.stderr
    data = json.loads(summary.read_text())
    assert set(data) == {"estimators", "rates_hz"}
    assert set(data["estimators"]) == {"ukf2d", "ema", "ir_raw"}
    for row in data["estimators"].values():
        assert set(row) == SUMMARY_ROWS and row["count"] > 100
    assert 0.0 < data["estimators"]["ukf2d"]["coverage_1sigma"] <= 1.0
    assert data["rates_hz"]["pidrone/cli/sensor/range"] == pytest.approx(57, rel=0.05)
    assert plot.stat().st_size > 10_000


def test_replay_of_a_missing_or_broken_log_says_so(tmp_path: Path) -> None:
    missing = pidrone("replay", str(tmp_path / "nope.lcmlog"))
    assert missing.returncode == 2 and "no such log file" in missing.stderr
    broken = tmp_path / "broken.lcmlog"
    broken.write_bytes(b"this is not an lcm log")
    result = pidrone("replay", str(broken))
    assert result.returncode == 2 and "Traceback" not in result.stderr


def test_replay_refuses_an_unknown_estimator(tmp_path: Path) -> None:
    result = pidrone("replay", str(tmp_path / "x.lcmlog"), "--estimators", "kalman9000")
    assert result.returncode == 2 and "unknown estimator" in result.stderr


def test_replay_refuses_a_student_file_it_cannot_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Exit 2 and the reason, before any log is read: no such file, or both parts' classes."""
    both = tmp_path / "both.py"
    both.write_text("class UKFStateEstimator2D: ...\n\n\nclass UKFStateEstimator7D: ...\n")
    log = str(tmp_path / "never-read.lcmlog")
    assert cli.main(["replay", log, "--student", str(tmp_path / "nope.py")]) == 2
    assert "student file not found" in capsys.readouterr().err
    assert cli.main(["replay", log, "--student", str(both)]) == 2
    err = capsys.readouterr().err
    assert "defines both UKFStateEstimator2D and" in err and "Traceback" not in err


def test_handout_spellings_of_the_launcher_flags() -> None:
    parser = cli.build_parser()
    args = parser.parse_args(
        [
            "up",
            "--student",
            "--primary",
            "ukf2d",
            "--others",
            "simulator",
            "--ir_var",
            "0.001",
            "--ir_throttled",
            "--imu_throttled",
            "-hz",
            "20",
        ]
    )
    assert launch_plan.student_file(args) == DEFAULT_STUDENT_FILE  # --student: the primary's
    assert (args.ir_var, args.ir_throttled, args.imu_throttled, args.hz) == (0.001, True, True, 20)
    plan = {s.name: s.argv for s in launch_plan.plan_services(args)}
    assert set(plan) == {"student", "simulator", "ema", "analytics"}
    assert "--ir-throttled" in plan["student"] and "20.0" in plan["student"]
    assert plan["simulator"][:2] == ["--ir-var", "0.001"]
    loop = parser.parse_args(["up", "--loop_hz", "45", "--others", "simulator", "ema"])
    plan = [s.name for s in launch_plan.plan_services(loop)]
    assert plan == ["ukf2d", "simulator", "ema", "analytics"]


@pytest.mark.parametrize("word", ["log", "calibrate"])
def test_the_first_word_of_a_two_word_command_names_them(
    word: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main([word]) == 2
    err = capsys.readouterr().err
    assert f"pidrone {word}: give one of: pidrone {word} " in err


# -- start-up: nothing heavy before a command needs it ----------------------------------------
HEAVY = ("filterpy", "scipy", "matplotlib", "starlette", "pymavlink", "jinja2", "pidrone.grader")


def modules_after(argv: list[str]) -> set[str]:
    """``sys.modules`` of a fresh interpreter once ``cli.main(argv)`` has exited."""
    code = (
        "import contextlib, io, json, sys\n"
        "from pidrone.services.tools import cli\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n"
        f"        cli.main({argv!r})\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    return set(json.loads(done.stdout))


def heavy(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY))


def test_pidrone_help_imports_no_command_and_nothing_heavy() -> None:
    modules = modules_after(["--help"])
    assert not heavy(modules), heavy(modules)
    commands = {c.module for c in command_table.COMMANDS} | {e.module for e in SERVICES.values()}
    imported = commands & modules
    assert not imported, "no command module: " + str(imported)
    assert "pidrone.services.runner" not in modules and "pidrone.interfaces.node" not in modules


@pytest.mark.parametrize(
    ("argv", "module"),
    [
        (["echo", "--help"], "pidrone.services.tools.echo"),
        (["hz", "--help"], "pidrone.services.tools.topics"),
        (["topic", "list", "--help"], "pidrone.services.tools.topics"),
        (["log", "info", "--help"], "pidrone.services.tools.log_info"),
        (["play", "--help"], "pidrone.services.recorder"),
        (["--version"], "pidrone.services.tools.cli"),
    ],
)
def test_a_commands_help_imports_its_module_alone(argv: list[str], module: str) -> None:
    modules = modules_after(argv)
    assert module in modules
    assert not heavy(modules) and "numpy" not in modules, heavy(modules)
    assert (
        "pidrone.services.tools.demo" not in modules
        and "pidrone.services.tools.doctor" not in modules
    )


def test_echo_help_imports_no_node_runtime_and_no_runner() -> None:
    """The most typed command's help: neither the Node runtime nor the runner (its logging and
    signal handlers), nor the entry points of other packages (importlib.metadata)."""
    modules = modules_after(["echo", "--help"])
    unwanted = {
        "pidrone.interfaces.node",
        "pidrone.interfaces.zenoh_node",
        "pidrone.services.runner",
        "importlib.metadata",
    }
    assert not unwanted & modules, unwanted & modules


def test_help_is_as_wide_as_the_terminal_says(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "57")
    text = cli._formatter("pidrone echo")
    assert text._width == 55  # type: ignore[attr-defined]  # argparse's own attribute


def test_the_grader_adds_its_commands_by_entry_point_and_services_name_none() -> None:
    """The grader's commands come from the entry-point group; each entry point is a command
    its ``register()`` returns, and every row names functions that exist."""
    points = importlib.metadata.entry_points(group=cli.ENTRY_POINT_GROUP)
    assert {ep.name for ep in points} == {
        "checkoff",
        "grade",
        "grade batch",
        "grade gradescope-bundle",
        "grade history",
        "grade prepare",
        "grade redteam",
    }
    assert not any(c.module.startswith("pidrone.grader") for c in command_table.COMMANDS)
    by_name = {c.name: c for c in cli.commands()}
    assert {ep.name for ep in points} <= set(by_name)
    for command in by_name.values():
        module = importlib.import_module(command.module)
        assert callable(getattr(module, command.add_arguments)), command
        assert callable(getattr(module, command.run)), command


def test_entry_points_first_distribution_on_the_path_wins(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for folder, dist, name, value in [
        ("first", "Tool_Kit-1.0.dist-info", "fly high", "toolkit.new:register"),
        ("second", "tool.kit-0.9.dist-info", "fly high", "toolkit.old:register"),
        ("second", "other-2.0.egg-info", "land", "other.cli:commands"),
    ]:
        info = tmp_path / folder / dist
        info.mkdir(parents=True)
        (info / "entry_points.txt").write_text(
            "[console_scripts]\nnot-ours = x:y\n\n"
            f"[{cli.ENTRY_POINT_GROUP}]\n# a comment\n{name} = {value}\nrun = hijack:it\n"
        )
    monkeypatch.setattr(sys, "path", [str(tmp_path / "first"), str(tmp_path / "second")])
    found = cli._entry_points()
    assert set(found) == {"fly high", "land"}, "ours (run) win a clash; other groups unread"
    assert found["fly high"].value == "toolkit.new:register"
    assert found["fly high"].module == "toolkit.new"
    (tmp_path / "first" / "Tool_Kit-1.0.dist-info" / "entry_points.txt").unlink()
    assert set(cli._entry_points()) == {"land"}, "the shadowed copy of Tool-Kit is not read"


@pytest.mark.parametrize(
    ("value", "why"),
    [
        ("pidrone.not_here:register", "cannot import pidrone.not_here:register"),
        ("pidrone.grader.cli:register", "returns no command of that name"),
    ],
)
def test_an_entry_point_that_cannot_serve_its_command_is_one_line(
    value: str, why: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """A drone image with the entry points but not the grader's code says so, exit code 2."""
    point = importlib.metadata.EntryPoint("grade x", value, cli.ENTRY_POINT_GROUP)
    with pytest.raises(SystemExit) as exit_info:
        cli._load(point)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1
    assert err.startswith("pidrone grade x: not available here (") and why in err


def test_the_version_is_the_installed_distributions(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    version = importlib.metadata.version("pidrone-ukf")
    assert capsys.readouterr().out == f"pidrone-ukf {version}\n"


# -- a mistyped word --------------------------------------------------------------------------
def refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """What ``pidrone argv`` says on stderr; it must exit 2 with one line."""
    try:
        code = cli.main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, (code, err)
    return err


@pytest.mark.parametrize(
    ("argv", "suggestion"),
    [
        (["eco", "sensor/range"], "'echo'"),
        (["topics"], "'topic list'"),
        (["run", "ukf", "--ir-var", "0.001"], "'ukf2d'"),
        (["log", "inf", "flight.lcmlog"], "'pidrone log info'"),
        (["echo", "sensor/range", "--feild", "range"], "--field"),
        (["hz", "sensor/imu", "--cont", "3"], "--count"),
        (["play", "x.lcmlog", "--lop"], "--loop"),
    ],
)
def test_a_mistyped_command_or_flag_gets_the_closest_one(
    argv: list[str], suggestion: str, capsys: pytest.CaptureFixture[str]
) -> None:
    err = refused(argv, capsys)
    assert ("did you mean" in err or "maybe you meant" in err) and suggestion in err, err


def test_a_bad_value_of_a_new_command_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert "FROM=TO" in refused(["play", "x.lcmlog", "--remap", "pidrone/flight"], capsys)
    assert "no wildcards" in refused(["play", "x.lcmlog", "--remap", "a/*=b"], capsys)
    assert "1 or more" in refused(["hz", "sensor/range", "--count", "0"], capsys)
    assert "above 0" in refused(["topic", "list", "--seconds", "soon"], capsys)


# -- keys as people type them ------------------------------------------------------------------
def test_a_key_not_under_pidrone_is_the_drones_own() -> None:
    assert absolute_key("sensor/range", "pi7") == "pidrone/pi7/sensor/range"
    assert absolute_key("**", "pi7") == "pidrone/pi7/**"
    assert absolute_key("pidrone/*/state/ukf2d", "pi7") == "pidrone/*/state/ukf2d"
    for bad in ("sensor//range", "/sensor", "sensor/**x", ""):
        with pytest.raises(ValueError, match="not a key expression") as info:
            absolute_key(bad, "pi7")
        assert "\n" not in str(info.value) and ".rs:" not in str(info.value)


def test_the_docs_never_spell_the_host_name_into_a_key() -> None:
    texts = {"README.md": (REPO / "README.md").read_text(), "cli": command_table.EXAMPLES}
    texts.update({p.name: p.read_text() for p in (REPO / "course_docs").rglob("*.md")})
    texts.update({c.name: c.epilog for c in command_table.COMMANDS})
    assert not [name for name, text in texts.items() if "$(hostname)" in text]


# -- play: which events, on which keys ---------------------------------------------------------
FLIGHT: list[Event] = [
    (1_000_000, "pidrone/flight/sensor/range", b"r"),
    (1_010_000, "pidrone/flight/sensor/imu", b"i"),
    (1_020_000, "pidrone/flight/truth/state", b"t"),
]


def keys_of(events: list[Event]) -> list[str]:
    return [key for _, key, _ in events]


def test_play_publishes_a_chosen_part_of_a_log_on_chosen_keys() -> None:
    assert play_plan(FLIGHT) == FLIGHT
    assert keys_of(play_plan(FLIGHT, keys=["sensor/*"])) == keys_of(FLIGHT)[:2]
    assert keys_of(play_plan(FLIGHT, keys=["pidrone/other/**", "truth/state"])) == [
        "pidrone/flight/truth/state"
    ]
    as_pi7 = ["pidrone/pi7/sensor/range", "pidrone/pi7/sensor/imu", "pidrone/pi7/truth/state"]
    assert keys_of(play_plan(FLIGHT, drone="pi7")) == as_pi7
    assert keys_of(play_plan(FLIGHT, remaps=[("pidrone/flight", "pidrone/pi7")])) == as_pi7
    renamed = play_plan(FLIGHT, remaps=[("sensor/range", "sensor/range_raw")], drone="pi7")
    assert keys_of(renamed)[:2] == ["pidrone/pi7/sensor/range_raw", "pidrone/pi7/sensor/imu"]
    # chunk by chunk: pidrone/fl is no start of pidrone/flight/...
    assert play_plan(FLIGHT, remaps=[("pidrone/fl", "pidrone/x")]) == FLIGHT
    assert [(u, p) for u, _, p in play_plan(FLIGHT, drone="pi7")] == [(u, p) for u, _, p in FLIGHT]


def test_play_refuses_to_merge_drones_or_to_play_nothing() -> None:
    two = [*FLIGHT, (1_030_000, "pidrone/other/sensor/range", b"r")]
    with pytest.raises(ValueError, match="drones flight, other: --drone pi7 would merge them"):
        play_plan(two, drone="pi7")
    assert len(play_plan(two, keys=["pidrone/flight/**"], drone="pi7")) == 3
    with pytest.raises(ValueError, match="no event of the log"):
        play_plan(FLIGHT, keys=["state/*"])
    assert parse_remap(" pidrone/flight = pidrone/pi7 ") == ("pidrone/flight", "pidrone/pi7")
    with pytest.raises(argparse.ArgumentTypeError):
        parse_remap("sensor/range=")


# -- hz and topic list: the figures ------------------------------------------------------------
def test_arrivals_give_the_rate_and_the_spread_of_the_gaps() -> None:
    arrivals = Arrivals(window=3)
    payload = encode(range_t())
    for now in (10.0, 10.1, 10.3, 10.6):
        arrivals.add("pidrone/d/sensor/range", payload, now=now)
    arrivals.add("pidrone/d/other", b"not lcm", now=10.0)
    other, rng = arrivals.rates()
    assert (other.type, other.count, other.rate_hz, other.window) == ("unknown", 1, 0.0, 0)
    assert (rng.type, rng.count, rng.window) == ("range_t", 4, 3)
    assert rng.rate_hz == pytest.approx(5.0)  # mean gap 0.2 s
    assert (rng.min_s, rng.max_s) == (pytest.approx(0.1), pytest.approx(0.3))
    assert rng.std_s == pytest.approx((0.02 / 3) ** 0.5)
    arrivals.add("pidrone/d/sensor/range", payload, now=11.0)  # the window keeps the last 3
    assert arrivals.rates()[1].min_s == pytest.approx(0.2)
    table = topic_table(arrivals.rates(), {"d": ["simulator", "ukf2d"]}, 2.0)
    assert "pidrone/d/sensor/range  range_t" in table and "  d: simulator, ukf2d" in table
    assert codec.type_name(range_t) == "range_t"


# -- log info ----------------------------------------------------------------------------------
def write_log(path: Path, events: list[Event]) -> Path:
    with EventLogWriter(path) as writer:
        for event in events:
            writer.write(*event)
    return path


def test_log_info_counts_keys_types_and_rates(
    up_down_events: list[Event], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = write_log(tmp_path / "flight.lcmlog", up_down_events)
    assert cli.main(["log", "info", str(log), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    counts: dict[str, int] = {}
    for _, key, _ in up_down_events:
        counts[key] = counts.get(key, 0) + 1
    assert {k["key"]: k["messages"] for k in info["keys"]} == counts
    assert info["messages"] == len(up_down_events) and info["size_bytes"] == log.stat().st_size
    times = [utime for utime, _, _ in up_down_events]
    assert info["duration_s"] == (max(times) - min(times)) / 1e6
    assert info["types"] == {
        "ground_truth_t": counts["pidrone/unit/truth/state"],
        "imu_t": counts["pidrone/unit/sensor/imu"],
        "range_t": counts["pidrone/unit/sensor/range"],
    }
    rates = {k["key"]: k["rate_hz"] for k in info["keys"]}
    assert rates["pidrone/unit/sensor/range"] == pytest.approx(57, rel=0.05)
    assert cli.main(["log", "info", str(log)]) == 0
    text = capsys.readouterr().out
    assert f"duration:  {(max(times) - min(times)) / 1e6:.3f} s" in text
    assert f"messages:  {len(up_down_events)}" in text
    assert f"pidrone/unit/sensor/range  {counts['pidrone/unit/sensor/range']:>7} msgs" in text


def test_log_info_of_an_empty_missing_or_broken_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    empty = write_log(tmp_path / "empty.lcmlog", [])
    assert cli.main(["log", "info", str(empty)]) == 0
    assert "messages:  0" in capsys.readouterr().out
    assert cli.main(["log", "info", str(tmp_path / "nope.lcmlog")]) == 2
    err = capsys.readouterr().err
    assert err == f"pidrone log info: no such log file: {tmp_path / 'nope.lcmlog'}\n"
    broken = tmp_path / "broken.lcmlog"
    broken.write_bytes(b"this is not an lcm log" * 10)
    assert cli.main(["log", "info", str(broken)]) == 2
    err = capsys.readouterr().err
    assert err == f"pidrone log info: {broken} holds no LCM event: is it an LCM log?\n"


def test_a_tool_that_cannot_reach_its_router_says_so_in_one_line() -> None:
    from tests.support.ports import free_port

    nobody = f"tcp/127.0.0.1:{free_port()}"
    done = subprocess.run(
        [sys.executable, "-m", "pidrone.services.tools.cli", "doctor", "--seconds", "0.5",
         "--mode", "client", "--connect", nobody],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 75, done.stderr  # worth trying again: the router is not up
    assert lines == [lines[0]] and "cannot open a Zenoh session" in lines[0], done.stderr
    assert "Traceback" not in done.stderr and ".rs:" not in done.stderr
