"""Replay speed: what the replay backend and the service layer add to the filter itself.

A 60 s simulated flight (profile up-down, seed 0) is replayed through the reference UKF exactly
as ``pidrone replay`` does it (``ReplayNode`` + ``ukf2d.build`` + ``node.spin()``; the node is
built inside the timing, since every replay builds one). The baseline is a bare loop that feeds
the same inputs, decoded beforehand and in the same order, straight to ``Ukf2d.on_range`` /
``on_imu``: the FilterPy predict/update calls and nothing else. Both runs must end on the same
estimate, so the comparison is of the same work.

A third loop is the bare one that also decodes each input from its payload and encodes each
estimate as a state_t (``codec`` and ``make_state``, as the services do): the least any replay
that reads and writes messages does. The replay against it is what the runtime itself
(``ReplayNode``, ``EstimatorService``'s checks and dispatch) adds.

The lower bound is the hand-written linear Kalman filter of the same model
(``pidrone.services.linear_kf``) over the same inputs: what one step costs in Python with numpy
and no sigma points. It too must end on the same estimate.

The overhead target is 30 %, on a machine where a bare FilterPy step costs under 100 µs as on
one where it costs 150: the replay's cost a message is fixed, so the cheaper the step, the more
it shows. The replay's figure says the step's cost beside it, so the two kinds can be told
apart. Above the target, a cProfile of one replay shows where the time goes.

    .venv/bin/python bench/replay_speed.py [--repeats 7] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import io
import pstats
import time
from collections.abc import Callable
from dataclasses import dataclass

import benchlib
import numpy as np
from benchlib import Figure

from pidrone.interfaces import ReplayNode, codec, decode, imu_t, range_t, state_t
from pidrone.interfaces.keys import Keys
from pidrone.services import ukf2d
from pidrone.services.estimator_base import make_state
from pidrone.services.linear_kf import LinearKalman2D
from pidrone.services.simulator import SimConfig
from pidrone.services.tools.scenario import simulated_events

DURATION_S = 60.0
OVERHEAD_TARGET = 0.30
DRONE = "benchreplay"

Event = tuple[int, str, bytes]
Input = tuple[bool, int, float]  # (is_range, header utime, range or accel_z)
Payload = tuple[bool, bytes]  # (is_range, the input's payload)


@dataclass
class Result:
    replay_s: float  # CPU seconds, best of the repeats
    bare_s: float
    replay_wall_s: float  # wall seconds, best of the repeats
    bare_wall_s: float
    events: int
    inputs: int
    estimates: int
    max_diff: float
    linear_s: float  # CPU seconds of the hand-written linear KF, best of the repeats
    linear_diff: float
    codec_s: float  # CPU seconds of the bare loop that decodes and encodes, best of the repeats
    profile: list[str] | None = None

    @property
    def overhead(self) -> float:
        return self.replay_s / self.bare_s - 1.0

    @property
    def step_us(self) -> float:
        """What one step of the bare FilterPy loop costs here, in µs."""
        return self.bare_s / self.inputs * 1e6

    @property
    def figures(self) -> list[Figure]:
        met = "met" if self.overhead <= OVERHEAD_TARGET else "NOT met"
        return [
            Figure(
                "replay 60 s up-down, ukf2d",
                self.replay_s,
                self.bare_s,
                "s CPU",
                "bare FilterPy loop",
                f"{DURATION_S / self.replay_s:.0f}x vs {DURATION_S / self.bare_s:.0f}x real time;"
                f" overhead {self.overhead * 100:+.1f} % (target <= {OVERHEAD_TARGET * 100:.0f} %"
                f" {met}); a bare step {self.step_us:.0f} µs",
            ),
            Figure(
                "replay over the bare loop with its messages decoded and encoded",
                self.replay_s,
                self.codec_s,
                "s CPU",
                "bare loop + decode + encode",
                f"what ReplayNode and EstimatorService add; decoding and encoding alone add "
                f"{(self.codec_s / self.bare_s - 1) * 100:+.1f} % to the bare loop",
            ),
            Figure(
                "per-step cost, bare FilterPy UKF",
                self.step_us,
                self.linear_s / self.inputs * 1e6,
                "µs",
                "hand-written linear KF (the lower bound)",
                f"{self.inputs} steps; same final estimate within {self.linear_diff:.0e}",
            ),
        ]

    def lines(self) -> list[str]:
        out = [
            f"## replay_speed: {DURATION_S:g} s scenario, {self.events} events "
            f"({self.inputs} sensor inputs, {self.estimates} estimates)",
            f"  replay (ReplayNode + ukf2d.build + spin)  {self.replay_s:.3f} s CPU "
            f"= {DURATION_S / self.replay_s:.0f}x real time   (wall {self.replay_wall_s:.3f} s)",
            f"  bare Ukf2d loop (pre-decoded inputs)      {self.bare_s:.3f} s CPU "
            f"= {DURATION_S / self.bare_s:.0f}x real time   (wall {self.bare_wall_s:.3f} s)",
            f"  bare loop + decode + encode               {self.codec_s:.3f} s CPU "
            f"= {DURATION_S / self.codec_s:.0f}x real time",
            f"  hand-written linear KF (same inputs)      {self.linear_s:.3f} s CPU "
            f"= {DURATION_S / self.linear_s:.0f}x real time   "
            f"({self.linear_s / self.inputs * 1e6:.1f} µs a step)",
            f"  overhead {self.overhead * 100:+.1f} %; "
            f"final estimates differ by {self.max_diff:.1e}",
        ]
        out += [f"  {f.line()}" for f in self.figures]
        if self.profile:
            out += ["  profile of one replay (overhead above target):", *self.profile]
        return out


def scenario() -> list[Event]:
    return simulated_events(SimConfig(profile="up-down", duration=DURATION_S, seed=0), DRONE)


def replay_config() -> ukf2d.Ukf2dConfig:
    """ukf2d's defaults, parsed the way ``pidrone replay`` parses them."""
    parser = argparse.ArgumentParser()
    ukf2d.add_arguments(parser)
    parser.set_defaults(innovations=False)  # as pidrone replay sets it
    return ukf2d.Ukf2dConfig.from_args(parser.parse_args([]))


def input_payloads(events: list[Event]) -> list[Payload]:
    """The sensor inputs' payloads in delivery order (timestamp, then input order, as
    ReplayNode)."""
    keys = Keys(DRONE)
    ordered = sorted(enumerate(events), key=lambda item: (item[1][0], item[0]))
    sensors = (keys.range, keys.imu)
    return [(key == keys.range, payload) for _, (_, key, payload) in ordered if key in sensors]


def decoded_inputs(events: list[Event]) -> list[Input]:
    """The sensor inputs in delivery order, decoded."""
    out: list[Input] = []
    for is_range, payload in input_payloads(events):
        if is_range:
            msg = decode(payload, range_t)
            out.append((True, msg.header.utime, float(msg.range)))
        else:
            msg = decode(payload, imu_t)
            out.append((False, msg.header.utime, float(msg.linear_acceleration[2])))
    return out


def run_replay(events: list[Event], config: ukf2d.Ukf2dConfig) -> ReplayNode:
    node = ReplayNode(events, name="replay", drone=DRONE)
    ukf2d.build(node, config)
    node.spin()
    return node


def run_bare(inputs: list[Input], config: ukf2d.Ukf2dConfig) -> ukf2d.Ukf2d:
    f = ukf2d.Ukf2d(ir_var=config.ir_var, accel_var=config.accel_var)
    on_range, on_imu = f.on_range, f.on_imu
    for is_range, utime, value in inputs:
        if is_range:
            on_range(utime, value)
        else:
            on_imu(utime, value)
    return f


def run_codec(payloads: list[Payload], config: ukf2d.Ukf2dConfig) -> list[bytes]:
    """The bare loop, decoding each input and encoding each estimate."""
    f = ukf2d.Ukf2d(ir_var=config.ir_var, accel_var=config.accel_var)
    read_range, read_imu = codec.decoder(range_t), codec.decoder(imu_t)
    write = codec.encoder(state_t)
    out: list[bytes] = []
    for seq, (is_range, payload) in enumerate(payloads):
        if is_range:
            msg = read_range(payload, "range")
            fresh = f.on_range(msg.header.utime, float(msg.range))
        else:
            imu = read_imu(payload, "imu")
            fresh = f.on_imu(imu.header.utime, float(imu.linear_acceleration[2]))
        if fresh and f.last_utime is not None:
            state = make_state(f.last_utime, seq, ukf2d.ESTIMATOR_NAME, *f.estimate())
            out.append(write(state))
    return out


def run_linear(inputs: list[Input], config: ukf2d.Ukf2dConfig) -> LinearKalman2D:
    kf = LinearKalman2D(config.ir_var, config.accel_var, ukf2d.INITIAL_VELOCITY_VAR)
    on_range, on_imu = kf.on_range, kf.on_imu
    for is_range, utime, value in inputs:
        if is_range:
            on_range(utime, value)
        else:
            on_imu(utime, value)
    return kf


def timed(fn: Callable[[], object]) -> tuple[float, float]:
    """(CPU seconds of this thread, wall seconds) of one call, from a collected heap.

    CPU time is the figure: the replay is single-threaded and CPU-bound, and its CPU time does
    not count the time other processes held the core, which wall time does on a busy machine.
    """
    gc.collect()
    c0, t0 = time.thread_time(), time.perf_counter()
    fn()
    return time.thread_time() - c0, time.perf_counter() - t0


# (file suffix, function) -> label: the entry points that split one replay into its parts.
# A part the code no longer has (0 calls) is left out of the listing.
_PROFILE_PARTS = (
    (("services/ukf2d.py", "on_range"), "filter: Ukf2d.on_range (FilterPy predict+update)"),
    (("services/ukf2d.py", "on_imu"), "filter: Ukf2d.on_imu (FilterPy predict)"),
    (("services/estimator_base.py", "_publish"), "EstimatorService._publish, of which:"),
    (("services/estimator_base.py", "fill_state"), "  fill_state (numpy -> state_t)"),
    (("services/estimator_base.py", "values_are_finite"), "  values_are_finite"),
    (("interfaces/node.py", "hand_over"), "  Publisher.hand_over"),
    (("interfaces/replay_node.py", "_prepare_window"), "ReplayNode._prepare_window, of which:"),
    (("interfaces/replay_node.py", "_deliveries"), "  decoding a window ahead"),
    (("interfaces/replay_node.py", "_encode_outputs"), "ReplayNode._encode_outputs (batches)"),
)
_PUBLISH = "EstimatorService._publish, of which:"
_DECODE = "  decoding a window ahead"
_ENCODE = "ReplayNode._encode_outputs (batches)"


def profile_replay(events: list[Event], config: ukf2d.Ukf2dConfig, top: int = 12) -> list[str]:
    """Where one replay spends its time: the filter, the publish path, the batches of decoding
    and encoding, the rest.

    Shares are under cProfile, which inflates code made of many small Python calls; they say
    where to look, the ablations in the README say what a change saves."""
    prof = cProfile.Profile()
    prof.enable()
    run_replay(events, config)
    prof.disable()
    stats = pstats.Stats(prof)
    table = stats.stats  # type: ignore[attr-defined]
    total = sum(v[2] for v in table.values())
    cumulative: dict[str, float] = {}
    advance_self = 0.0
    for (filename, _, func), (_, _, tottime, cumtime, _) in table.items():
        path = filename.replace("\\", "/")
        for (suffix, name), label in _PROFILE_PARTS:
            if func == name and path.endswith(suffix):
                cumulative[label] = cumulative.get(label, 0.0) + cumtime
        if func == "_advance_to" and path.endswith("interfaces/replay_node.py"):
            advance_self += tottime
    out = [f"    one replay under cProfile: {total:.3f} s"]
    for _, label in _PROFILE_PARTS:
        if label not in cumulative:
            continue
        seconds = cumulative[label]
        out.append(f"      {label:<52} {seconds:6.3f} s  {seconds / total * 100:5.1f} %")
    filt = sum(v for k, v in cumulative.items() if k.startswith("filter"))
    # _prepare_window encodes the last batch before decoding the next: count each part once
    batches = cumulative.get(_DECODE, 0.0) + cumulative.get(_ENCODE, 0.0)
    rest = total - filt - cumulative.get(_PUBLISH, 0.0) - batches - advance_self
    out.append(
        f"      {'ReplayNode._advance_to itself (the event loop)':<52} {advance_self:6.3f} s"
        f"  {advance_self / total * 100:5.1f} %"
    )
    out.append(
        f"      {'the rest (dispatch, checks in EstimatorService)':<52} {rest:6.3f} s"
        f"  {rest / total * 100:5.1f} %"
    )
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    listing = buf.getvalue().splitlines()
    start = next((i for i, line in enumerate(listing) if "ncalls" in line), len(listing))
    out.append(f"    top {top} functions by self time:")
    out += [f"      {_short(line.strip())}" for line in listing[start:] if line.strip()]
    return out


def _short(line: str) -> str:
    """Trim site-packages and checkout prefixes from a pstats line."""
    for marker in ("site-packages/", str(benchlib.ROOT) + "/"):
        head, sep, tail = line.partition(marker)
        if sep:
            line = head[: head.rfind(" ") + 1] + tail
    return line


def run(repeats: int = 7, profile: bool | None = None) -> Result:
    """Time both, interleaved, best of ``repeats``; profile when the overhead is over target
    (or when ``profile`` is True)."""
    events = scenario()
    config = replay_config()
    inputs = decoded_inputs(events)
    payloads = input_payloads(events)
    node = run_replay(events, config)  # also the warm-up of both
    bare = run_bare(inputs, config)
    estimates = node.outputs_on(node.keys.state(ukf2d.ESTIMATOR_NAME))
    last = decode(estimates[-1].payload, state_t)
    mean, _ = bare.estimate()
    max_diff = float(np.max(np.abs(np.asarray(last.mean) - mean)))
    linear = run_linear(inputs, config)
    assert linear.x is not None
    linear_diff = float(np.max(np.abs(linear.x - mean)))
    by_hand = run_codec(payloads, config)
    assert decode(by_hand[-1], state_t).mean == last.mean, "the codec loop ends elsewhere"
    # Interleaved, so a burst of load elsewhere on the machine hits both; the best of each is
    # the run least disturbed (cache and frequency effects of load reach CPU time too).
    replay_runs: list[tuple[float, float]] = []
    bare_runs: list[tuple[float, float]] = []
    linear_runs: list[tuple[float, float]] = []
    codec_runs: list[tuple[float, float]] = []
    for _ in range(repeats):
        replay_runs.append(timed(lambda: run_replay(events, config)))
        bare_runs.append(timed(lambda: run_bare(inputs, config)))
        linear_runs.append(timed(lambda: run_linear(inputs, config)))
        codec_runs.append(timed(lambda: run_codec(payloads, config)))
    result = Result(
        min(c for c, _ in replay_runs),
        min(c for c, _ in bare_runs),
        min(w for _, w in replay_runs),
        min(w for _, w in bare_runs),
        len(events),
        len(inputs),
        len(estimates),
        max_diff,
        min(c for c, _ in linear_runs),
        linear_diff,
        min(c for c, _ in codec_runs),
    )
    if profile or (profile is None and result.overhead > OVERHEAD_TARGET):
        result.profile = profile_replay(events, config)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=7, help="best of this many runs each")
    parser.add_argument("--profile", action="store_true", help="profile even under target")
    args = parser.parse_args()
    result = run(args.repeats, True if args.profile else None)
    print("\n".join(result.lines()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
