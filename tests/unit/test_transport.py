"""How a pidrone process joins Zenoh: the flags, the options they make and the config built from
them, for every mode, and the errors of bad input. No session is opened."""

from __future__ import annotations

import argparse
import json
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from pidrone.interfaces import transport
from pidrone.interfaces.transport import RouterRefused, build_config
from pidrone.interfaces.transport_options import (
    CLIENT_CONNECT_TIMEOUT_MS,
    DEFAULT_RENDEZVOUS,
    RENDEZVOUS_ENV,
    TransportOptions,
    add_transport_arguments,
    options_from_args,
)

RENDEZVOUS = "tcp/127.0.0.1:17447"


def get(conf: zenoh.Config, path: str) -> object:
    return json.loads(conf.get_json(path))


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(exit_on_error=False)
    add_transport_arguments(parser)
    return parser.parse_args(argv)


@pytest.fixture
def listening() -> Iterator[str]:
    """A plain TCP listener on loopback (something answers there, but it is no Zenoh router)."""
    with socket.create_server(("127.0.0.1", 0)) as server:
        yield f"tcp/127.0.0.1:{server.getsockname()[1]}"


# -- options and flags -------------------------------------------------------------------------
def test_the_default_is_loopback_peer_at_the_rendezvous(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(RENDEZVOUS_ENV, raising=False)
    opts = TransportOptions()
    assert opts.is_default_loopback and opts.rendezvous == DEFAULT_RENDEZVOUS
    monkeypatch.setenv(RENDEZVOUS_ENV, RENDEZVOUS)
    assert TransportOptions().rendezvous == RENDEZVOUS  # read when the options are made


@pytest.mark.parametrize(
    "opts",
    [
        TransportOptions(connect=("tcp/10.0.0.1:7447",)),
        TransportOptions(listen=("tcp/0.0.0.0:7447",)),
        TransportOptions(mode="client"),
        TransportOptions(mode="router"),
        TransportOptions(config=Path("zenoh.json5")),
    ],
)
def test_any_flag_but_mode_peer_leaves_default_loopback(opts: TransportOptions) -> None:
    assert not opts.is_default_loopback


def test_mode_peer_alone_is_still_default_loopback() -> None:
    assert TransportOptions(mode="peer").is_default_loopback


def test_to_argv_reproduces_the_options_in_a_child() -> None:
    opts = TransportOptions(
        mode="client",
        connect=("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"),
        listen=("tcp/0.0.0.0:0",),
        config=Path("/etc/pidrone/zenoh.json5"),
        rendezvous=RENDEZVOUS,
    )
    assert options_from_args(parse(opts.to_argv())) == opts


def test_flags_default_to_loopback(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(RENDEZVOUS_ENV, raising=False)
    opts = options_from_args(parse([]))
    assert opts == TransportOptions(rendezvous=DEFAULT_RENDEZVOUS)
    assert opts.to_argv() == ["--rendezvous", DEFAULT_RENDEZVOUS]


def test_short_flags_repeat() -> None:
    opts = options_from_args(parse(["-e", "tcp/a:1", "-e", "tcp/b:2", "-l", "tcp/0.0.0.0:3"]))
    assert opts.connect == ("tcp/a:1", "tcp/b:2") and opts.listen == ("tcp/0.0.0.0:3",)


def test_an_unknown_mode_is_refused_by_the_parser() -> None:
    with pytest.raises(argparse.ArgumentError, match="invalid choice"):
        parse(["--mode", "mesh"])


# -- configs -----------------------------------------------------------------------------------
def test_default_peer_listens_on_the_rendezvous_without_multicast() -> None:
    conf = build_config(TransportOptions(rendezvous=RENDEZVOUS))
    assert get(conf, "mode") == "peer"
    assert get(conf, "listen/endpoints") == [RENDEZVOUS]
    assert get(conf, "connect/endpoints") == []
    assert get(conf, "scouting/multicast/enabled") is False


def test_a_later_peer_listens_on_an_ephemeral_port_and_joins_the_rendezvous() -> None:
    conf = build_config(TransportOptions(rendezvous=RENDEZVOUS), listen_on_rendezvous=False)
    assert get(conf, "mode") == "peer"
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert get(conf, "connect/endpoints") == [RENDEZVOUS]


def test_connect_alone_means_a_client_that_keeps_trying() -> None:
    conf = build_config(TransportOptions(connect=("tcp/10.0.0.1:7447",), rendezvous=RENDEZVOUS))
    assert get(conf, "mode") == "client"
    assert get(conf, "connect/endpoints") == ["tcp/10.0.0.1:7447"]
    assert get(conf, "connect/timeout_ms") == {"client": CLIENT_CONNECT_TIMEOUT_MS}
    assert get(conf, "connect/exit_on_failure") == {"client": False}
    assert RENDEZVOUS not in json.dumps(get(conf, "listen/endpoints"))


def test_a_peer_that_connects_elsewhere_gets_no_client_retries() -> None:
    conf = build_config(TransportOptions(mode="peer", connect=("tcp/10.0.0.1:7447",)))
    assert get(conf, "mode") == "peer"
    assert get(conf, "connect/endpoints") == ["tcp/10.0.0.1:7447"]
    assert get(conf, "connect/timeout_ms") is None


def test_a_router_listens_where_it_is_told() -> None:
    conf = build_config(TransportOptions(mode="router", listen=("tcp/0.0.0.0:7447",)))
    assert get(conf, "mode") == "router"
    assert get(conf, "listen/endpoints") == ["tcp/0.0.0.0:7447"]
    assert get(conf, "scouting/multicast/enabled") is False


def test_a_config_file_is_the_base_and_flags_override_it(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        '{ mode: "client", // a classroom file\n'
        '  connect: { endpoints: ["tcp/192.168.1.2:7447"] },\n'
        "  scouting: { multicast: { enabled: true } } }\n"
    )
    conf = build_config(TransportOptions(config=path))
    assert get(conf, "mode") == "client"
    assert get(conf, "connect/endpoints") == ["tcp/192.168.1.2:7447"]
    assert get(conf, "scouting/multicast/enabled") is True  # the file's choice, kept
    assert get(conf, "connect/timeout_ms") is None  # a file says its own retry policy

    overridden = build_config(TransportOptions(config=path, connect=("tcp/10.0.0.9:7447",)))
    assert get(overridden, "connect/endpoints") == ["tcp/10.0.0.9:7447"]


def test_a_missing_config_file_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "nope.json5"
    with pytest.raises(FileNotFoundError, match=r"nope\.json5"):
        build_config(TransportOptions(config=missing))


def test_a_malformed_config_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "broken.json5"
    path.write_text("{ mode: ")
    with pytest.raises(zenoh.ZError):
        build_config(TransportOptions(config=path))


@pytest.mark.parametrize(
    "opts",
    [
        TransportOptions(connect=("not-an-endpoint",)),
        TransportOptions(listen=("tcp-without-address",)),
        TransportOptions(mode="mesh"),  # past argparse, e.g. built in code
    ],
)
def test_bad_endpoints_and_modes_are_refused(opts: TransportOptions) -> None:
    with pytest.raises(zenoh.ZError):
        build_config(opts)


# -- a router that refuses ---------------------------------------------------------------------
def test_a_refusing_router_is_told_apart_from_one_that_is_down(listening: str) -> None:
    conf = build_config(TransportOptions(connect=(listening,)))
    error = zenoh.ZError(f"Unable to connect to any of [{listening}]")
    refusal = transport._refusal(conf, error)
    assert isinstance(refusal, RouterRefused)
    assert "without credentials" in str(refusal) and listening in str(refusal)


def test_a_router_that_is_down_is_no_refusal() -> None:
    with socket.create_server(("127.0.0.1", 0)) as server:
        closed = f"tcp/127.0.0.1:{server.getsockname()[1]}"
    conf = build_config(TransportOptions(connect=(closed,)))
    assert transport._refusal(conf, zenoh.ZError(f"Unable to connect to any of [{closed}]")) is None


def test_refused_credentials_name_the_user(listening: str) -> None:
    conf = build_config(TransportOptions(connect=(listening,)))
    conf.insert_json5("transport/auth/usrpwd/user", '"pi7"')
    conf.insert_json5("transport/auth/usrpwd/password", '"secret"')
    refusal = transport._refusal(conf, zenoh.ZError("Unable to connect to any of [...]"))
    assert refusal is not None and "user pi7" in str(refusal)
    assert "secret" not in str(refusal)


def test_other_errors_and_peers_are_never_refusals(listening: str) -> None:
    client = build_config(TransportOptions(connect=(listening,)))
    assert transport._refusal(client, zenoh.ZError("some other failure")) is None
    peer = build_config(TransportOptions(mode="peer", connect=(listening,)))
    assert transport._refusal(peer, zenoh.ZError("Unable to connect to any of [...]")) is None
