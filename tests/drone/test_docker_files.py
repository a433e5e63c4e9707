"""The deployment files of ``docker/``, checked without a docker engine.

``docker/validate.py`` holds the checks (CI and a person run it as a script); here each one is
a test, each with a companion that feeds it something broken and sees it object. The last test
runs the drone's uplink exactly as ``drone.yml`` starts it, between a drone's loopback peers and
a router made from ``zenoh-router.json5``, and a client made from ``drone-client.json5``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import re
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import json5
import lcm
import pytest
import zenoh

from pidrone.interfaces import Keys, TransportOptions, range_t
from pidrone.interfaces.zenoh_node import ZenohNode
from tests.support.ports import free_port
from tests.support.waiting import wait_until

# Until pyproject.toml's dev extras list PyYAML, a fresh environment skips this module, saying so.
yaml = pytest.importorskip("yaml", reason="PyYAML is missing: add pyyaml to the dev extras")

REPO = Path(__file__).resolve().parents[2]


def _load_validator() -> ModuleType:
    path = REPO / "docker" / "validate.py"
    spec = importlib.util.spec_from_file_location("docker_validate", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


validate = _load_validator()
DOCKER = validate.DOCKER_DIR
ENV_IDS = list(validate.ENVIRONMENTS)


def _cases() -> Iterator[Any]:
    """One case per pidrone service command and environment; a command the CLI does not offer
    yet is an expected failure that names it, and passes by itself once it is wired."""
    for env_name, env in validate.ENVIRONMENTS.items():
        for name in validate.COMPOSE_FILES:
            for command in validate.service_commands(DOCKER / name, env):
                missing = validate.unwired_command(command.argv)
                reason = f"{missing} is not wired into the CLI yet"
                marks = [pytest.mark.xfail(reason=reason, strict=False)] if missing else []
                yield pytest.param(command, id=f"{command.label}-{env_name}", marks=marks)


@pytest.fixture(scope="module")
def schema() -> dict[str, Any]:
    return validate.compose_schema()


# -- the vendored schema -----------------------------------------------------------------------
def test_the_vendored_schema_is_the_file_its_readme_names() -> None:
    readme = (validate.SCHEMA_PATH.parent / "README.md").read_text()
    recorded = re.search(r"sha256: `([0-9a-f]{64})`", readme)
    assert recorded, "schemas/README.md must record the schema's sha256"
    digest = hashlib.sha256(validate.SCHEMA_PATH.read_bytes()).hexdigest()
    assert digest == recorded.group(1)
    assert (validate.SCHEMA_PATH.parent / "LICENSE.compose-spec").read_text().count("Apache")


# -- compose files against the Compose Specification -------------------------------------------
@pytest.mark.parametrize("env_name", ENV_IDS)
@pytest.mark.parametrize("compose_file", validate.COMPOSE_FILES)
def test_compose_file_follows_the_compose_specification(
    compose_file: str, env_name: str, schema: dict[str, Any]
) -> None:
    document = validate.load_compose(DOCKER / compose_file, validate.ENVIRONMENTS[env_name])
    assert validate.schema_errors(document, schema) == []


def test_the_schema_refuses_a_broken_compose_file(schema: dict[str, Any]) -> None:
    document = validate.load_compose(DOCKER / "drone.yml", validate.REQUIRED_ENV)
    document["services"]["ukf2d"]["devices"] = "/dev/i2c-1"  # a string, not a list
    document["services"]["ema"]["restrat"] = "always"  # a misspelt key
    errors = validate.schema_errors(document, schema)
    assert any(e.startswith("services/ukf2d/devices") for e in errors), errors
    assert any("restrat" in e for e in errors), errors


def test_a_missing_required_variable_says_how_to_set_it() -> None:
    with pytest.raises(validate.InterpolationError, match="getent group i2c"):
        validate.load_compose(DOCKER / "drone.yml", {})


@pytest.mark.parametrize(
    ("text", "env", "expected"),
    [
        ("${A}", {"A": "x"}, "x"),
        ("${A}", {}, ""),
        ("${A:-d}", {"A": ""}, "d"),
        ("${A-d}", {"A": ""}, ""),
        ("${A-d}", {}, "d"),
        ("${A:+alt}", {"A": "x"}, "alt"),
        ("${A:+alt}", {}, ""),
        ("$A/$$B", {"A": "x"}, "x/$B"),
        ("tcp/${R:-pidrone-router.local}:7447", {}, "tcp/pidrone-router.local:7447"),
    ],
)
def test_interpolation_follows_compose(text: str, env: dict[str, str], expected: str) -> None:
    assert validate.interpolate(text, env) == expected


# -- service commands through the real parser --------------------------------------------------
@pytest.mark.parametrize("command", list(_cases()))
def test_service_command_parses_with_the_pidrone_cli(command: Any) -> None:
    assert validate.parse_error(command.argv) is None


def test_the_parser_check_refuses_a_wrong_flag() -> None:
    error = validate.parse_error(["run", "ukf2d", "--ir-varience", "0.001"])
    assert error is not None and "unrecognized arguments" in error


def test_the_recorder_command_is_read_from_its_shell_wrapper() -> None:
    commands = validate.service_commands(DOCKER / "base.yml", validate.REQUIRED_ENV)
    recorder = next(c for c in commands if c.service == "recorder")
    assert recorder.argv[:2] == ("record", "pidrone/**")
    # compose's $$ is the shell's $: the file name is made at start, by the shell.
    assert "/data/flight-$stamp.lcmlog" in recorder.argv


def test_an_unwired_command_is_named() -> None:
    assert validate.unwired_command(("run", "no_such_service")) == "pidrone run no_such_service"
    assert validate.unwired_command(("no-such-command",)) == "pidrone no-such-command"
    assert validate.unwired_command(("run", "ukf2d")) is None


# -- what the schema cannot check --------------------------------------------------------------
@pytest.mark.parametrize("env_name", ENV_IDS)
@pytest.mark.parametrize("compose_file", validate.COMPOSE_FILES)
def test_compose_file_gives_each_service_what_it_needs(compose_file: str, env_name: str) -> None:
    path = DOCKER / compose_file
    assert validate.compose_problems(path, validate.ENVIRONMENTS[env_name]) == []


def _drone_service(name: str) -> tuple[dict[str, Any], list[str]]:
    document = validate.load_compose(DOCKER / "drone.yml", validate.EXAMPLE_ENV)
    service = document["services"][name]
    return service, validate.pidrone_argv(service["command"])


def test_the_semantic_check_sees_a_serial_port_the_container_lacks() -> None:
    service, argv = _drone_service("imu_bridge")
    service["devices"] = ["/dev/ttyUSB0:/dev/ttyUSB0"]
    problems = validate.service_problems(DOCKER, "imu_bridge", service, argv)
    assert any("/dev/ttyAMA0" in p for p in problems), problems


def test_the_semantic_check_sees_an_i2c_bus_the_container_lacks() -> None:
    service, argv = _drone_service("ir_driver")
    argv[argv.index("--bus") + 1] = "3"
    problems = validate.service_problems(DOCKER, "ir_driver", service, argv)
    assert any("/dev/i2c-3" in p for p in problems), problems


def test_the_semantic_check_sees_an_unmounted_config_and_a_missing_file() -> None:
    service, argv = _drone_service("uplink")
    service["volumes"] = ["./no-such.json5:/etc/pidrone/other.json5:ro"]
    problems = validate.service_problems(DOCKER, "uplink", service, argv)
    problems += validate.missing_bind_sources(DOCKER, "uplink", service)
    assert any("is not a mounted file" in p for p in problems), problems
    assert any("no-such.json5 does not exist" in p for p in problems), problems


def test_the_semantic_check_sees_a_healthcheck_on_the_wrong_port() -> None:
    document = validate.load_compose(DOCKER / "base.yml", validate.EXAMPLE_ENV)
    dashboard = document["services"]["dashboard"]
    argv = validate.pidrone_argv(dashboard["command"])
    assert validate.service_problems(DOCKER, "dashboard", dashboard, argv) == []
    argv[argv.index("--port") + 1] = "8766"
    problems = validate.service_problems(DOCKER, "dashboard", dashboard, argv)
    assert any("healthcheck" in p for p in problems), problems


def test_the_router_image_is_the_zenoh_release_of_the_python_package(tmp_path: Path) -> None:
    classroom = yaml.safe_load((DOCKER / "classroom.yml").read_text())
    classroom["services"]["zenoh-router"]["image"] = "eclipse/zenoh:0.11.0"
    (tmp_path / "classroom.yml").write_text(yaml.safe_dump(classroom))
    for mounted in ("base.yml", "zenoh-router.json5", "drone-client.json5"):
        (tmp_path / mounted).write_text((DOCKER / mounted).read_text())
    problems = validate.compose_problems(tmp_path / "classroom.yml", validate.REQUIRED_ENV)
    assert any("does not match eclipse-zenoh" in p for p in problems), problems


# -- Dockerfiles -------------------------------------------------------------------------------
@pytest.mark.parametrize("dockerfile", validate.DOCKERFILES)
def test_dockerfile_passes_hadolint(dockerfile: str) -> None:
    result = validate.hadolint(DOCKER / dockerfile)
    assert result.returncode == 0, result.stdout + result.stderr


def test_hadolint_fails_a_careless_dockerfile(tmp_path: Path) -> None:
    careless = tmp_path / "Dockerfile"
    careless.write_text("FROM debian:latest\nRUN apt-get update && apt-get install -y curl\n")
    result = validate.hadolint(careless)
    assert result.returncode != 0
    # The config under test ignores none of these: latest tag, apt lists kept, recommends.
    for rule in ("DL3007", "DL3009", "DL3015"):
        assert rule in result.stdout, result.stdout


def test_every_ignored_hadolint_rule_says_why() -> None:
    lines = validate.HADOLINT_CONFIG.read_text().splitlines()
    for i, line in enumerate(lines):
        rule = re.fullmatch(r"\s*-\s*(DL\d{4}|SC\d{4})\s*", line)
        if rule:
            assert i > 0 and lines[i - 1].lstrip().startswith("#"), f"{rule.group(1)}: no reason"
            assert rule.group(1) in "\n".join(lines[max(0, i - 6) : i]), "the reason names it"


@pytest.mark.parametrize("dockerfile", validate.DOCKERFILES)
def test_build_context_sends_what_the_dockerfile_needs_and_no_more(dockerfile: str) -> None:
    assert validate.dockerignore_problems(DOCKER / dockerfile) == []


def test_the_context_check_sees_a_folder_left_out(tmp_path: Path) -> None:
    dockerfile = tmp_path / "Dockerfile.base"
    dockerfile.write_text((DOCKER / "Dockerfile.base").read_text())
    ignore = (DOCKER / "Dockerfile.base.dockerignore").read_text().replace("!services/\n", "")
    (tmp_path / "Dockerfile.base.dockerignore").write_text(ignore)
    problems = validate.dockerignore_problems(dockerfile)
    assert any("leaves out services/" in p for p in problems), problems


@pytest.mark.skipif(shutil.which("dpkg") is None, reason="needs a Debian system (dpkg)")
def test_the_library_probe_names_the_debian_package_a_wheel_links() -> None:
    # lcm's manylinux wheel links the system's GLib instead of bundling it: without the probe
    # the image would lack libglib2.0-0 and `import lcm` would fail on the drone.
    lcm_dir = Path(lcm.__file__).parent
    result = subprocess.run(
        ["sh", str(DOCKER / "runtime-debs.sh"), str(lcm_dir)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "libglib2.0-0" in result.stdout.split(), result.stdout


def test_dockerignore_matching() -> None:
    patterns = ["*", "!interfaces/", "**/__pycache__"]
    assert validate.ignored(".venv/bin/python", patterns)
    assert not validate.ignored("interfaces/keys.py", patterns)
    assert validate.ignored("interfaces/__pycache__/keys.cpython-311.pyc", patterns)


# -- JSON5 Zenoh configs -----------------------------------------------------------------------
def test_router_config_is_a_router_listening_on_the_classroom_port() -> None:
    router = json5.loads(validate.ROUTER_CONFIG.read_text())
    assert router["mode"] == "router"
    assert "tcp/0.0.0.0:7447" in router["listen"]["endpoints"]
    assert router["scouting"]["multicast"]["enabled"] is False
    # zenoh itself accepts it (the same Rust core as the zenohd of the image).
    assert json.loads(zenoh.Config.from_file(str(validate.ROUTER_CONFIG)).get_json("mode")) == (
        "router"
    )


def test_client_config_loads_through_the_transport_as_a_client_of_the_router() -> None:
    conf = validate.zenoh_config(validate.CLIENT_CONFIG)
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/pidrone-router.local:7447"]


def test_connect_flag_replaces_the_client_configs_placeholder_router() -> None:
    conf = validate.zenoh_config(validate.CLIENT_CONFIG, connect=["tcp/192.168.1.10:7447"])
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/192.168.1.10:7447"]


def test_json5_configs_agree_with_each_other() -> None:
    assert validate.json5_problems() == []


def test_the_json5_check_refuses_a_config_that_is_not_json5(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    broken = tmp_path / "zenoh-router.json5"
    broken.write_text('{ mode: "router", listen: { endpoints: ["tcp/0.0.0.0:7447"] ')
    monkeypatch.setattr(validate, "ROUTER_CONFIG", broken)
    assert any("not JSON5" in p for p in validate.json5_problems())


def test_validate_script_reports_no_problem() -> None:
    result = subprocess.run(
        [sys.executable, str(DOCKER / "validate.py")], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 problem(s)" in result.stdout


# -- the deployment's Zenoh topology, live -----------------------------------------------------
def _uplink_argv(rendezvous: str, classroom: str) -> list[str]:
    """drone.yml's uplink command, with its container paths and fixed ports made this test's."""
    env = {**validate.REQUIRED_ENV, "PIDRONE_ROUTER": "classroom.invalid"}
    document = validate.load_compose(DOCKER / "drone.yml", env)
    service = document["services"]["uplink"]
    mounts = {target: source for source, target in validate.volume_mounts(service)}
    replace = {
        "tcp/127.0.0.1:7447": rendezvous,
        "tcp/classroom.invalid:7447": classroom,
        **{target: str((DOCKER / source).resolve()) for target, source in mounts.items()},
    }
    return [replace.get(arg, arg) for arg in validate.pidrone_argv(service["command"])]


@pytest.mark.zenoh
def test_the_uplink_carries_a_drones_loopback_peers_to_the_classroom(tmp_path: Path) -> None:
    drone = "docker_it_" + str(free_port())
    keys = Keys(drone)
    rendezvous = f"tcp/127.0.0.1:{free_port()}"
    classroom = f"tcp/127.0.0.1:{free_port()}"
    router_conf = zenoh.Config.from_file(str(validate.ROUTER_CONFIG))
    router_conf.insert_json5("listen/endpoints", json.dumps([classroom]))
    received: list[float] = []
    stderr = tmp_path / "uplink.err"
    with (
        zenoh.open(router_conf) as _router,
        ZenohNode("ir_driver", drone, TransportOptions(rendezvous=rendezvous)) as sensor,
        zenoh.open(validate.zenoh_config(validate.CLIENT_CONFIG, connect=[classroom])) as client,
        open(stderr, "wb") as err,
    ):
        subscriber = client.declare_subscriber(
            Keys("*").range, lambda sample: received.append(len(sample.payload.to_bytes()))
        )
        argv = [*_uplink_argv(rendezvous, classroom), "--drone", drone]
        uplink = subprocess.Popen(
            [sys.executable, "-m", "pidrone.services.tools.cli", *argv],
            stdout=subprocess.DEVNULL,
            stderr=err,
            stdin=subprocess.DEVNULL,
        )
        try:
            publisher = sensor.publisher(keys.range, range_t)
            msg = range_t()
            msg.range, msg.min_range, msg.max_range = 0.42, 0.05, 1.2

            def delivered() -> bool:
                msg.header.seq += 1
                msg.header.utime = sensor.now_utime()
                publisher.publish(msg)
                return bool(received)

            assert wait_until(delivered, 30.0), "no range reading reached the classroom client"
            expected = {keys.alive("ir_driver"), keys.alive("router")}

            def both_alive() -> bool:
                replies = client.liveliness().get(keys.alive(), timeout=2.0)
                return expected <= {str(r.ok.key_expr) for r in replies if r.ok is not None}

            assert wait_until(both_alive, 30.0), f"the classroom does not see {expected}"
            uplink.send_signal(signal.SIGINT)
            assert uplink.wait(timeout=10) == 0, stderr.read_text()
        finally:
            if uplink.poll() is None:
                uplink.kill()
                uplink.wait(5)
            subscriber.undeclare()
    assert "ERROR" not in stderr.read_text() and "Traceback" not in stderr.read_text()
