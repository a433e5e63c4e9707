"""``pidrone play LOG``: publish a recorded or simulated log on its keys, or on another
drone's, at its own pace; ``--start S --duration D`` plays only the part from S seconds into
the log for D seconds (``rosbag play -s S -u D``). Playing is the recorder module's
(:class:`pidrone.services.recorder.Player`); this module chooses the part of the log.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Self

from pidrone.interfaces.eventlog import Event
from pidrone.services.recorder import PlayConfig, Player, add_play_arguments, build_player

if TYPE_CHECKING:
    from pidrone.interfaces import Node


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_play_arguments(parser)
    parser.add_argument(
        "-s",
        "--start",
        type=float,
        default=0.0,
        metavar="S",
        help="start S seconds into the log (its first event played is the first at or after "
        "S; like rosbag play -s)",
    )
    parser.add_argument(
        "-u",
        "--duration",
        type=float,
        metavar="D",
        help="play only D seconds of the log from --start (like rosbag play -u)",
    )


def window(events: list[Event], start_s: float, duration_s: float | None) -> list[Event]:
    """The events from ``start_s`` seconds after the first one, for ``duration_s`` seconds
    (``[start, start + duration)``; to the end when None). Raises ``ValueError`` when none is
    left, naming the log's length."""
    if not events:
        return events
    first, last = events[0][0], events[-1][0]
    begin = first + round(start_s * 1e6)
    end = math.inf if duration_s is None else begin + round(duration_s * 1e6)
    kept = [event for event in events if begin <= event[0] < end]
    if not kept:
        span = (last - first) / 1e6
        asked = f"--start {start_s:g}" + (
            "" if duration_s is None else f" --duration {duration_s:g}"
        )
        raise ValueError(f"{asked} leaves no event: the log's events span {span:.3f} s")
    return kept


@dataclass(frozen=True)
class PlayPartConfig:
    """``pidrone play``: the recorder's options, and the part of the log to play."""

    play: PlayConfig
    start_s: float = 0.0
    duration_s: float | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        if not (math.isfinite(args.start) and args.start >= 0):
            raise ValueError(f"--start must be a number of seconds >= 0, got {args.start}")
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"--duration must be a number of seconds > 0, got {args.duration}")
        return cls(PlayConfig.from_args(args), args.start, args.duration)


def build(node: Node, config: PlayPartConfig) -> Player:
    player = build_player(node, config.play)
    if config.start_s > 0 or config.duration_s is not None:
        player.events = window(player.events, config.start_s, config.duration_s)
        node.log.info(
            "playing %d events from %g s into the log%s",
            len(player.events),
            config.start_s,
            "" if config.duration_s is None else f", for {config.duration_s:g} s",
        )
    return player
