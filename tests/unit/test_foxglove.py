"""``pidrone foxglove`` without a bus: the course's Foxglove layout names only keys the demo
publishes and fields their schemas have, the key patterns and options, and ``pidrone up
--foxglove``'s plan."""

from __future__ import annotations

import json
import math
import socket
import sys
from pathlib import Path
from typing import Any

import pytest

from pidrone.interfaces import Keys
from pidrone.interfaces.keys import message_type_for
from pidrone.interfaces.lcm_json import json_schema
from pidrone.services import foxglove_server
from pidrone.services.foxglove_server import FoxgloveConfig, key_patterns
from pidrone.services.tools import cli, launch_plan, launcher, up
from tests.support.foxglove import LAYOUT, LAYOUT_DRONE, Series, layout_series, parse_path

# What `pidrone demo` (and `pidrone up --others simulator`) publishes: the simulator's sensors
# and truth, ukf2d's and the EMA's estimates, their analysis, ukf2d's innovations.
_SIM = Keys(LAYOUT_DRONE)
DEMO_KEYS = {
    _SIM.range,
    _SIM.imu,
    _SIM.truth,
    *(_SIM.state(e) for e in ("ukf2d", "ema")),
    *(_SIM.analysis(e) for e in ("ukf2d", "ema")),
    _SIM.innovation("ukf2d"),
}
# The Plot panel's math modifiers (Foxglove's docs, "Math modifiers").
MODIFIERS = {"abs", "acos", "asin", "atan", "ceil", "cos", "derivative", "log", "log1p", "log2"}
MODIFIERS |= {"log10", "negative", "round", "sign", "sin", "sqrt", "tan", "trunc"}


def leaf_schema(series: Series) -> dict[str, Any]:
    """The schema of the value a series plots, walked down its fields from its topic's type;
    ``KeyError``/``AssertionError`` for a field or an index the schema does not have."""
    msg_type = message_type_for(series.topic)
    assert msg_type is not None, series
    schema = json_schema(msg_type)
    for name, index in series.fields:
        schema = schema["properties"][name]
        if index is not None:
            assert schema["type"] == "array", (series, name)
            assert index < schema.get("maxItems", math.inf), (series, name)
            schema = schema["items"]
    return schema


def mosaic_panels(node: str | dict[str, Any]) -> list[str]:
    if isinstance(node, str):
        return [node]
    return mosaic_panels(node["first"]) + mosaic_panels(node["second"])


def test_the_layout_shows_the_handouts_two_views_from_the_demos_keys() -> None:
    layout = json.loads(LAYOUT.read_text())
    assert set(mosaic_panels(layout["layout"])) == set(layout["configById"])
    series = layout_series(layout)
    plotted = {(s.panel, s.topic, s.fields, s.modifier) for s in series}
    assert plotted == {
        ("Height Readings", _SIM.range, (("range", None),), None),
        ("Height Readings", _SIM.state("ema"), (("mean", 0),), None),
        ("Height Readings", _SIM.state("ukf2d"), (("mean", 0),), None),
        ("Height Readings", _SIM.truth, (("z", None),), None),
        ("UKF Analysis", _SIM.analysis("ukf2d"), (("error", None),), None),
        ("UKF Analysis", _SIM.analysis("ukf2d"), (("stddev", None),), None),
        ("UKF Analysis", _SIM.analysis("ukf2d"), (("stddev", None),), "negative"),
    }
    for s in series:
        assert s.topic in DEMO_KEYS, s
        assert leaf_schema(s)["type"] == "number", s  # a plottable value
        assert s.modifier is None or s.modifier in MODIFIERS, s
    paths = [p for config in layout["configById"].values() for p in config["paths"]]
    assert all(p["timestampMethod"] == "receiveTime" and p["label"] for p in paths), paths


def test_a_path_the_schema_does_not_have_is_caught() -> None:
    """The walk above fails for a field or a shape the schema does not have."""
    with pytest.raises(KeyError):
        leaf_schema(parse_path("p", "", f"{_SIM.state('ukf2d')}.means[0]"))
    with pytest.raises(AssertionError):
        leaf_schema(parse_path("p", "", f"{_SIM.truth}.z[0]"))
    with pytest.raises(ValueError):
        parse_path("p", "", f"/{_SIM.truth}.z")  # a topic is the key: no leading slash


def test_patterns_are_the_drones_or_every_drones_without_overlaps() -> None:
    assert key_patterns(("sensor/range", "state/*"), "pi7") == [
        "pidrone/pi7/sensor/range",
        "pidrone/pi7/state/*",
    ]
    assert key_patterns(("**",), "*") == ["pidrone/*/**"]
    # one pattern that another includes would deliver its keys twice
    assert key_patterns(("state/*", "**", "pidrone/pi7/state/ukf2d"), "pi7") == ["pidrone/pi7/**"]
    assert key_patterns(("state/*", "state/*"), "pi7") == ["pidrone/pi7/state/*"]


@pytest.mark.parametrize(
    ("options", "says"),
    [
        ({"port": 70000}, "--port must be in 0..65535"),
        ({"silence": 0.0}, "--silence must be a positive"),
        ({"silence": math.nan}, "--silence must be a positive"),
        ({"keys": ("sensor//range",)}, "not a key expression"),
    ],
)
def test_bad_options_are_one_line(options: dict[str, Any], says: str) -> None:
    with pytest.raises(ValueError, match=says) as info:
        FoxgloveConfig(**options)
    assert "\n" not in str(info.value)


def test_up_plans_the_foxglove_server_as_its_command_and_checks_its_port() -> None:
    parser = cli.build_parser()
    args = parser.parse_args(
        ["up", "--others", "simulator", "--foxglove", "--foxglove-port", "9123", "--host", "::"]
    )
    plan = launch_plan.plan_services(args)
    assert [s.name for s in plan] == ["ukf2d", "simulator", "ema", "analytics", "foxglove"]
    command = launcher.Launcher(plan, ["--drone", "vm"]).command(plan[-1])
    assert command == [
        sys.executable,
        *("-m", "pidrone.services.tools.cli", "foxglove"),
        *("--port", "9123", "--host", "::", "--drone", "vm"),
    ]
    default = launch_plan.plan_services(parser.parse_args(["up", "--foxglove"]))[-1]
    assert default.args is not None and default.args.port == foxglove_server.DEFAULT_PORT
    assert "foxglove" not in [s.name for s in launch_plan.plan_services(parser.parse_args(["up"]))]
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        plan = launch_plan.plan_services(
            parser.parse_args(["up", "--foxglove", "--foxglove-port", str(port)])
        )
        with pytest.raises(launch_plan.PlanError, match=f"port {port} is in use.*--foxglove-port"):
            up.check_viewer_port(plan, launch_plan.FOXGLOVE)


def test_a_launch_file_starts_it_with_its_options(tmp_path: Path) -> None:
    path = tmp_path / "up.toml"
    path.write_text('[simulator]\n[foxglove]\nkeys = ["state/*", "analysis/*"]\nsilence = 2\n')
    plan = launch_plan.plan_services(cli.build_parser().parse_args(["up", "--launch", str(path)]))
    fox = plan[-1]
    assert fox.argv == ["foxglove", "--keys", "state/*", "analysis/*", "--silence", "2"]
    path.write_text("[foxglove]\nsilence = -1\n")
    args = cli.build_parser().parse_args(["up", "--launch", str(path)])
    with pytest.raises(launch_plan.PlanError, match="foxglove: --silence must be a positive"):
        launch_plan.preflight(launch_plan.plan_services(args), str(path))


def test_its_help_teaches_by_example(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["foxglove", "--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert "examples:\n  pidrone foxglove " in text and "--all-drones" in text
    assert "pidrone-layout.json" in text
