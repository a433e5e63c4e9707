"""A bare ukf2d: the same work as ``pidrone run ukf2d`` with none of the runtime around it.

A plain zenoh-python peer holding the rendezvous subscribes to a drone's range and IMU keys
(callbacks on Zenoh's own thread, as ``ZenohNode`` declares them), decodes each payload, takes
one step of the reference filter (``Ukf2d``) under a lock and puts the resulting state_t. No
input checks, no counters, no logging, no liveliness token. It is the latency benchmark's third
baseline: the ratio against it is what the Node runtime and ``EstimatorService`` add to a
service doing this work by hand. It stops on SIGINT/SIGTERM or after ``--max-seconds``.
"""

from __future__ import annotations

import argparse
import threading

import benchlib
import zenoh

from pidrone.interfaces import Keys, codec, imu_t, range_t, state_t
from pidrone.services.estimator_base import make_state
from pidrone.services.ukf2d import ESTIMATOR_NAME, Ukf2d


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rendezvous", required=True, metavar="ENDPOINT")
    parser.add_argument("--drone", required=True)
    parser.add_argument("--max-seconds", type=float, default=120.0, metavar="S")
    args = parser.parse_args()

    stop = benchlib.child_stop_event()

    keys = Keys(args.drone)
    read_range, read_imu = codec.decoder(range_t), codec.decoder(imu_t)
    write_state = codec.encoder(state_t)
    ukf = Ukf2d()
    lock = threading.Lock()
    session = benchlib.open_listening_session(args.rendezvous)
    try:
        publisher = session.declare_publisher(keys.state(ESTIMATOR_NAME))
        seq = 0

        def publish() -> None:
            nonlocal seq
            assert ukf.last_utime is not None
            msg = make_state(ukf.last_utime, seq, ESTIMATOR_NAME, *ukf.estimate())
            publisher.put(write_state(msg))
            seq += 1

        def on_range(sample: zenoh.Sample) -> None:
            msg = read_range(sample.payload.to_bytes(), keys.range)
            with lock:
                if ukf.on_range(msg.header.utime, msg.range):
                    publish()

        def on_imu(sample: zenoh.Sample) -> None:
            msg = read_imu(sample.payload.to_bytes(), keys.imu)
            with lock:
                if ukf.on_imu(msg.header.utime, msg.linear_acceleration[2]):
                    publish()

        subscribers = [
            session.declare_subscriber(key, zenoh.handlers.Callback(handle, indirect=False))
            for key, handle in ((keys.range, on_range), (keys.imu, on_imu))
        ]
        benchlib.serve_until_stopped(
            stop, args.max_seconds, "bare ukf2d", [*subscribers, publisher]
        )
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
