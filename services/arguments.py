"""The command-line options every service and every ``pidrone`` command on the bus takes.

A module of its own, importing only what the options need, so that a command's ``--help``
does not import the runner (logging, signals) to describe them.
"""

from __future__ import annotations

import argparse

from pidrone.interfaces.keys import default_drone_name
from pidrone.interfaces.transport_options import add_transport_arguments


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """``--drone``, ``--verbose`` and the transport's options (``--mode``, ``--connect``, ...)."""
    parser.add_argument(
        "--drone",
        default=default_drone_name(),
        help="drone name in the keys pidrone/<drone>/... (default: $PIDRONE_DRONE or host name)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    add_transport_arguments(parser)
