"""The dashboard's web server: the page, its assets, ``/healthz`` and the ``/ws`` stream.

``create_app(hub)`` is a Starlette app over a ``Hub``; ``run_dashboard(args)`` opens the Zenoh
node, feeds the hub from it and serves the app with uvicorn on a socket bound beforehand (so a
port in use is a clear error, not a traceback, and ``--port 0`` picks a free one).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path

import anyio
import uvicorn
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from pidrone.interfaces.transport_options import options_from_args
from pidrone.interfaces.zenoh_node import ZenohNode
from pidrone.services.dashboard import PortInUseError, bind_socket, dashboard_url, open_browser
from pidrone.services.dashboard.clients import Client, ClientMessageError, parse_client_message
from pidrone.services.dashboard.hub import FRAME_PERIOD_S, STATUS_PERIOD_S, Hub, feed, log
from pidrone.services.runner import install_stop_signals, setup_logging

STATIC_DIR = Path(__file__).resolve().parent / "static"
GRACEFUL_SHUTDOWN_S = 3
# Sending to a page that went away raises one of these, depending on when it noticed.
_GONE = (WebSocketDisconnect, RuntimeError, OSError)


def create_app(hub: Hub) -> Starlette:
    """The dashboard's routes over ``hub``; its lifespan runs the frame pump."""

    async def index(request: Request) -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    async def healthz(request: Request) -> JSONResponse:
        return JSONResponse(hub.health())

    async def stream(websocket: WebSocket) -> None:
        await websocket.accept()
        client_addr = websocket.client
        peer = f"{client_addr.host}:{client_addr.port}" if client_addr else ""
        client = hub.connect(peer)
        try:
            # Whichever ends first (the page went away, or the server closes) ends the other.
            async with anyio.create_task_group() as group:

                async def until_done(work: Callable[[], Awaitable[None]]) -> None:
                    await work()
                    group.cancel_scope.cancel()

                group.start_soon(until_done, lambda: _send_frames(websocket, client))
                group.start_soon(until_done, lambda: _receive_requests(websocket, client, hub))
        finally:
            hub.disconnect(client)
        with contextlib.suppress(*_GONE):
            await websocket.close()

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        pump = asyncio.create_task(_pump_forever(hub))
        try:
            yield
        finally:
            pump.cancel()
            hub.close_clients()
            with contextlib.suppress(asyncio.CancelledError):
                await pump

    return Starlette(
        routes=[
            Route("/", index),
            Route("/healthz", healthz),
            WebSocketRoute("/ws", stream),
            Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
        ],
        lifespan=lifespan,
    )


async def _send_frames(websocket: WebSocket, client: Client) -> None:
    """Send the client's frames as they come; it alone waits when its connection is slow."""
    while (frame := await client.next_frame()) is not None:
        try:
            await websocket.send_text(frame)
        except _GONE:
            return
        client.frames_sent += 1


async def _receive_requests(websocket: WebSocket, client: Client, hub: Hub) -> None:
    """Take ``{"subscribe": drone}`` requests until the page goes away."""
    while True:
        try:
            message = await websocket.receive()
        except _GONE:
            return
        if message["type"] == "websocket.disconnect":
            return
        try:
            drone = parse_client_message(message.get("text"))
        except ClientMessageError as exc:
            hub.bad_message(client, exc)
            continue
        hub.watch(client, drone)


async def _pump_forever(hub: Hub) -> None:
    loop = asyncio.get_running_loop()
    next_status = loop.time()
    while True:
        await asyncio.sleep(FRAME_PERIOD_S)
        # Whatever goes wrong in one round must not stop the stream for every page.
        try:
            hub.pump()
            if loop.time() >= next_status:
                hub.publish_status()
                next_status = loop.time() + STATUS_PERIOD_S
        except Exception as exc:
            hub.warn.warning("pump", f"dashboard frame pump failed: {type(exc).__name__}: {exc}")


# -- running it ------------------------------------------------------------------------------
def run_dashboard(args: argparse.Namespace) -> int:
    """``pidrone dashboard``: serve until Ctrl-C; 2 when the port or Zenoh cannot be had."""
    setup_logging(args.verbose)
    logging.getLogger("uvicorn").setLevel(logging.DEBUG if args.verbose else logging.WARNING)
    try:
        sock = bind_socket(args.host, args.port)
    except PortInUseError as exc:
        log.error(
            "cannot serve the dashboard on %s:%d: %s. Is another dashboard running? "
            "Choose another port with --port N (or --port 0 for any free one).",
            args.host,
            args.port,
            exc.strerror or exc,
        )
        return 2
    try:
        node = ZenohNode("dashboard", drone=args.drone, transport=options_from_args(args))
    except Exception as exc:  # zenoh raises ZError for bad endpoints or config
        sock.close()
        log.error("cannot open a Zenoh session: %s", exc)
        return 2
    url = dashboard_url(args.host, sock.getsockname()[1])
    hub = Hub(preferred_drone=args.drone)
    config = uvicorn.Config(
        create_app(hub),
        log_config=None,
        access_log=False,
        ws="websockets-sansio",
        lifespan="on",
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
    )
    server = uvicorn.Server(config)
    with node:
        feed(node, hub)
        # uvicorn handles SIGINT/SIGTERM while it serves, then raises the signal again once it
        # has stopped: this handler takes that one, so the exit is clean. A Ctrl-C before
        # uvicorn's handlers are in (a slow start) tells the server to stop as soon as it is up.
        install_stop_signals(None, lambda: setattr(server, "should_exit", True))
        log.info("dashboard on %s (Ctrl-C stops it)", url)
        if args.host in ("0.0.0.0", "::"):
            log.info("listening on every interface: other machines use this one's address")
        if args.browser:
            open_browser(url)
        asyncio.run(server.serve(sockets=[sock]))
    sock.close()
    log.info("dashboard stopped")
    return 0
