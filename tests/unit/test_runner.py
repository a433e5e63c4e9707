"""How a service that cannot open its session exits: a wrong password or a malformed config is
a configuration error (2, never restarted by ``pidrone up``); a router that is not up yet is
worth trying again (EX_TEMPFAIL, restarted as any crash is)."""

from __future__ import annotations

import zenoh

from pidrone.interfaces.transport import RouterRefused
from pidrone.services.runner import EXIT_NO_SESSION, session_failure_code
from pidrone.services.tools import launcher


def test_refused_credentials_are_a_configuration_error() -> None:
    refused = RouterRefused("the router at tcp/10.0.0.1:7447 refused these credentials")
    assert session_failure_code(refused) == launcher.EXIT_CONFIG == 2


def test_a_router_that_does_not_answer_is_retried() -> None:
    down = zenoh.ZError("Unable to connect to any of [Single(tcp/127.0.0.1:7447)]! at x.rs:1.")
    assert session_failure_code(down) == EXIT_NO_SESSION != launcher.EXIT_CONFIG


def test_a_malformed_endpoint_is_a_configuration_error() -> None:
    assert session_failure_code(zenoh.ZError("invalid endpoint tcp//")) == 2
