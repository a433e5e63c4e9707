"""The web dashboard: Height Readings and UKF Analysis views, live from Zenoh.

``pidrone dashboard`` serves a page (default http://127.0.0.1:8765/) that shows, for the drone
you pick among those heard on ``pidrone/*/...``:

* **Height Readings**: the raw range readings (orange), the UKF estimate with its ±1σ band
  (blue: ``ukf2d``, or your ``ukf2d_student``, selectable), the EMA (pink) and the ground truth
  when a simulator publishes it (black), scrolling live; pause, drag across a chart to zoom,
  double-click to return, and a 5/10/30/60 s window;
* **UKF Analysis**: the UKF's error against ground truth inside its ±1σ and ±2σ envelopes, and
  the share of errors inside ±1σ (about 68 % for a well-tuned filter);
* **Top View**, on a drone with a 7-D estimator (``ukf7d``, ``ukf7d_student``): the x, y plane
  from above, each estimate's path, its ±1σ ellipse and yaw, the 7-D truth and the camera's
  valid poses;
* every key's message rate, and "no data for N s" as soon as one goes silent.

It listens to ``pidrone/*/sensor/**``, ``truth/**``, ``state/**`` and ``analysis/**`` over one
Zenoh session and streams batched frames to each page over a WebSocket; a slow page drops
frames for itself alone. ``GET /healthz`` gives the same counters as JSON. The page's scripts
and its charting library are served by the dashboard itself: no internet needed.

examples:
  pidrone dashboard                                  # beside `pidrone up ...` on this machine
  pidrone dashboard --port 9000 --no-browser
  pidrone dashboard --drone pi-07                    # the drone shown to a page that picks none
  pidrone dashboard --connect tcp/192.168.1.10:7447  # a classroom router's drones
  pidrone dashboard --host 0.0.0.0                   # let other machines open the page
  pidrone up --others simulator --dashboard          # the services and the dashboard together
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import sys
import threading
import webbrowser

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
# The kernel's send buffer of each page's connection (accepted sockets inherit it from the
# listening one). Left to autotune it grows to megabytes: a stalled page would then hold
# seconds of stale frames in the kernel before its own bounded queue drops anything.
SEND_BUFFER_BYTES = 64 * 1024

log = logging.getLogger("pidrone.dashboard")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        metavar="N",
        help=f"HTTP port of the page (default {DEFAULT_PORT}; 0 picks a free one)",
    )
    parser.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help=f"address to listen on (default {DEFAULT_HOST}, this machine only; "
        "0.0.0.0 lets other machines open the page)",
    )
    parser.add_argument(
        "--no-browser",
        dest="browser",
        action="store_false",
        help="print the page's address but do not open a browser",
    )


def dashboard_main(args: argparse.Namespace) -> int:
    """``pidrone dashboard``: returns 0 after Ctrl-C, 2 if the port or Zenoh is unavailable."""
    if not 0 <= args.port <= 65535:
        log.error("--port must be in 0..65535, got %d", args.port)
        return 2
    # lazy: `pidrone dashboard --help` and `pidrone up` import this package, not the web server
    from pidrone.services.dashboard.server import run_dashboard

    return run_dashboard(args)


def dashboard_url(host: str, port: int) -> str:
    """The address to open for a server listening on ``host:port``."""
    if host in ("", "0.0.0.0"):
        host = "127.0.0.1"
    elif host == "::":
        host = "::1"
    if ":" in host:
        host = f"[{host}]"
    return f"http://{host}:{port}/"


def browser_available() -> bool:
    """Whether opening a browser makes sense here: never on a headless Linux box (where
    ``webbrowser`` would start a text browser in the terminal)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_browser(url: str) -> None:
    """Open ``url`` in the user's browser, in the background, when there is a screen."""
    if not browser_available():
        log.info("no display: open %s in a browser", url)
        return
    log.info("opening %s in your browser", url)
    threading.Thread(target=webbrowser.open, args=(url,), daemon=True).start()


def port_answers(host: str, port: int, timeout: float = 0.1) -> bool:
    """Whether something accepts TCP connections on ``host:port`` now."""
    target = "127.0.0.1" if host in ("", "0.0.0.0") else ("::1" if host == "::" else host)
    try:
        with socket.create_connection((target, port), timeout=timeout):
            return True
    except OSError:
        return False


class PortInUseError(OSError):
    pass


def bind_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port``; ``PortInUseError`` when it is taken."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT, not a listener
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
    try:
        sock.bind((host, port))
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise PortInUseError(exc.errno, exc.strerror) from None
    return sock
