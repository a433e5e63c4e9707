"""A bare Zenoh echo: every sample on ``--ping`` is put back, unchanged, on ``--pong``.

It is the transport baseline of the benchmarks: the same machine, the same kind of session
(a peer listening on the rendezvous, as the first pidrone process does) and a Python callback,
but no decoding, filtering or encoding. It stops on SIGINT/SIGTERM or after ``--max-seconds``.
"""

from __future__ import annotations

import argparse

import benchlib
import zenoh


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rendezvous", required=True, metavar="ENDPOINT")
    parser.add_argument("--ping", required=True, metavar="KEY")
    parser.add_argument("--pong", required=True, metavar="KEY")
    parser.add_argument("--max-seconds", type=float, default=120.0, metavar="S")
    args = parser.parse_args()

    stop = benchlib.child_stop_event()

    session = benchlib.open_listening_session(args.rendezvous)
    try:
        publisher = session.declare_publisher(args.pong)

        def on_sample(sample: zenoh.Sample) -> None:
            publisher.put(sample.payload)

        subscriber = session.declare_subscriber(args.ping, on_sample)
        benchlib.serve_until_stopped(stop, args.max_seconds, "echo", [subscriber, publisher])
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
