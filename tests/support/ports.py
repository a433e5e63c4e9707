"""Ports for a test's own rendezvous, dashboard or router (TCP, loopback) and LCM multicast
(UDP)."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP port on loopback that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def free_udp_port() -> int:
    """A UDP port that nothing is bound to right now: a test's own LCM multicast port, so
    that tests running at once never hear each other (LCM binds its port with SO_REUSEADDR,
    so two tests on one port would share every message)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("0.0.0.0", 0))
        return int(sock.getsockname()[1])
