"""``pidrone pub KEY TYPE [FIELD=VALUE ...]``: publish a message from the command line, like
``rostopic pub``.

    pidrone pub sensor/range range_t range=0.4                    # one message, then exit
    pidrone pub sensor/range range_t range=0.4 --rate 10 -n 5     # five, at 10 Hz
    pidrone pub sensor/imu imu_t linear_acceleration.2=0.5 --rate 50   # until Ctrl-C
    pidrone pub state/mine state_t estimator=mine mean=[0.3,0.0]

A key that does not begin with ``pidrone/`` is the drone's own (``--drone``). TYPE is one of
the LCM types (``range_t``, ``imu_t``, ``ground_truth_t``, ``state_t``, ``ukf_stats_t``, and the
7-D UKF's ``flow_t``, ``camera_pose_t``, ``ground_truth_7d_t``) and must be the one the key
carries. A FIELD is a name, dotted into nested messages and arrays
(``header.frame_id``, ``linear_acceleration.2``); a VALUE is a number, a list (``[0,0,1]``) or,
for a text field, any text. The header is stamped for each message, as a sensor does:
``header.utime`` the time now (µs), ``header.seq`` counting from 0, unless given. A range_t's
``min_range`` and ``max_range`` are the simulator's (0 and 3 m) unless given, so that its
readings count as valid; a state_t's ``n`` follows ``mean``, and its covariance is zero unless
given.
"""

from __future__ import annotations

import argparse
import ast
import math
from typing import TYPE_CHECKING, Any, NamedTuple, Self

from pidrone.interfaces.keys import absolute_key, message_type_for
from pidrone.interfaces.lcmtypes import pidrone as lcmtypes

if TYPE_CHECKING:
    from pidrone.interfaces import Node

TYPE_NAMES = (
    "range_t",
    "imu_t",
    "ground_truth_t",
    "state_t",
    "ukf_stats_t",
    "flow_t",
    "camera_pose_t",
    "ground_truth_7d_t",
)
RANGE_DEFAULTS = {"min_range": 0.0, "max_range": 3.0}  # the simulator's
WAIT_FOR_SUBSCRIBERS_S = 2.0


class FieldError(ValueError):
    """A FIELD=VALUE that does not fit the message: says which and why, in one line."""


def message_type(name: str) -> type:
    if name not in TYPE_NAMES:
        raise ValueError(f"no message type {name!r}: choose from {', '.join(TYPE_NAMES)}")
    found: type = getattr(lcmtypes, name)
    return found


def _literal(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return text


def _coerce(value: Any, like: Any, where: str) -> Any:
    """``value`` as the type of the field's current value ``like``."""
    if isinstance(like, bool):  # camera_pose_t's valid: true/false as typed, or 1/0
        flag = value.lower() if isinstance(value, str) else value
        if flag in (True, 1, "true"):
            return True
        if flag in (False, 0, "false"):
            return False
        raise FieldError(f"{where} is true or false, not {value!r}")
    if isinstance(like, str):
        return value if isinstance(value, str) else str(value)
    if isinstance(like, float | int):
        if isinstance(value, str):
            try:
                value = float(value)  # nan, inf: said below
            except ValueError:
                raise FieldError(f"{where} is a number, not {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FieldError(f"{where} is a number, not {value!r}")
        if isinstance(like, int) and not isinstance(like, float):
            if not float(value).is_integer():
                raise FieldError(f"{where} is a whole number, not {value!r}")
            return int(value)
        if not math.isfinite(float(value)):
            raise FieldError(f"{where} must be finite, not {value!r}")
        return float(value)
    if isinstance(like, list):
        if not isinstance(value, list | tuple):
            raise FieldError(f"{where} is a list, e.g. [0, 0, 1], not {value!r}")
        template = like[0] if like else 0.0
        return [_coerce(item, template, f"{where}[{i}]") for i, item in enumerate(value)]
    raise FieldError(f"{where} cannot be set from the command line")


def set_field(msg: Any, path: str, text: str) -> None:
    """Set ``path`` (dotted names and indices) of ``msg`` from ``text``."""
    parts = path.split(".")
    target: Any = msg
    for depth, part in enumerate(parts[:-1]):
        where = ".".join(parts[: depth + 1])
        target = _child(target, part, where)
    last, value = parts[-1], _literal(text)
    if isinstance(target, list):
        if not last.isdigit() or int(last) >= len(target):
            raise FieldError(f"{path}: {last} is not an index of a list of {len(target)}")
        target[int(last)] = _coerce(value, target[int(last)], path)
        return
    slots = getattr(target, "__slots__", ())
    if last not in slots:
        raise FieldError(
            f"{type(target).__name__} has no field {last!r} (fields: {', '.join(slots)})"
        )
    current = getattr(target, last)
    if hasattr(current, "__slots__"):
        raise FieldError(f"{path} is a {type(current).__name__}: set its fields ({path}.FIELD=...)")
    dimensions = dict(zip(slots, getattr(target, "__dimensions__", ()), strict=False))
    fixed = dimensions.get(last)
    template: Any = current
    if current == []:  # a variable-length array: its element type from its dimensions
        template = [[0.0]] if fixed is not None and len(fixed) == 2 else [0.0]
    coerced = _coerce(value, template, path)
    if (
        isinstance(coerced, list)
        and fixed
        and isinstance(fixed[0], int)
        and len(coerced) != fixed[0]
    ):
        raise FieldError(f"{path} holds {fixed[0]} values, not {len(coerced)}")
    setattr(target, last, coerced)


def _child(target: Any, part: str, where: str) -> Any:
    if isinstance(target, list):
        if part.isdigit() and int(part) < len(target):
            return target[int(part)]
        raise FieldError(f"{where}: {part} is not an index of a list of {len(target)}")
    if part not in getattr(target, "__slots__", ()):
        raise FieldError(f"{type(target).__name__} has no field {part!r}")
    return getattr(target, part)


def build_message(msg_type: type, fields: list[str]) -> tuple[Any, set[str]]:
    """The message the FIELD=VALUE words make, and the header fields they set."""
    msg = msg_type()
    if msg_type.__name__ == "range_t":
        for name, value in RANGE_DEFAULTS.items():
            setattr(msg, name, value)
    given: set[str] = set()
    for word in fields:
        path, sep, text = word.partition("=")
        if not sep or not path:
            raise FieldError(f"{word!r} is not FIELD=VALUE (e.g. range=0.4)")
        set_field(msg, path, text)
        if path.startswith("header."):
            given.add(path.split(".")[1])
    if msg_type.__name__ == "state_t":
        explicit_n = any(w.split("=", 1)[0] == "n" for w in fields)
        if not explicit_n:
            msg.n = len(msg.mean)
        if len(msg.mean) != msg.n:
            raise FieldError(f"n is {msg.n} but mean holds {len(msg.mean)} values")
        if not msg.covariance:
            msg.covariance = [[0.0] * msg.n for _ in range(msg.n)]
        if len(msg.covariance) != msg.n or any(len(row) != msg.n for row in msg.covariance):
            raise FieldError(f"covariance must be {msg.n}x{msg.n}, as mean is long")
    return msg, given


class Pub:
    """Publishes one message, or ``count`` of them (or until stopped) at ``rate_hz``."""

    def __init__(
        self,
        node: Node,
        key: str,
        msg: Any,
        given: set[str],
        rate_hz: float | None,
        count: int | None,
    ) -> None:
        self.node = node
        self.key = key
        self.msg = msg
        self.given = given
        self.rate_hz = rate_hz
        self.count = 1 if rate_hz is None and count is None else count
        self.published = 0
        self._publisher = node.publisher(key, type(msg))

    def _stamp(self) -> None:
        header = self.msg.header
        if "utime" not in self.given:
            header.utime = self.node.now_utime()
        if "seq" not in self.given:
            header.seq = self.published

    def run(self) -> None:
        self.node.wait_for_subscribers([self.key], timeout=WAIT_FOR_SUBSCRIBERS_S)
        rate = self.node.rate(self.rate_hz) if self.rate_hz is not None else None
        while self.node.ok() and (self.count is None or self.published < self.count):
            self._stamp()
            self._publisher.publish(self.msg)
            self.published += 1
            if self.count is not None and self.published >= self.count:
                break
            if rate is not None:
                rate.sleep()
        self.node.wait(0.2)  # a put leaves the session's queues before it closes
        self.node.log.info(
            "published %d %s on %s", self.published, type(self.msg).__name__, self.key
        )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("key", metavar="KEY", help="sensor/range (this drone's) or pidrone/D/...")
    parser.add_argument("type", metavar="TYPE", help=", ".join(TYPE_NAMES))
    parser.add_argument(
        "fields", nargs="*", metavar="FIELD=VALUE", help="e.g. range=0.4, linear_acceleration.2=1"
    )
    parser.add_argument(
        "-r", "--rate", type=float, metavar="HZ", help="publish at HZ until Ctrl-C (or -n N)"
    )
    parser.add_argument(
        "-n", "--count", type=int, metavar="N", help="publish N messages, then exit"
    )


class PubConfig(NamedTuple):
    """What ``pidrone pub`` publishes; checked when made, so a wrong word exits 2 at once."""

    key: str  # relative keys are the node's drone's: resolved in build
    type_name: str
    fields: tuple[str, ...] = ()
    rate_hz: float | None = None
    limit: int | None = None  # -n; `count` is tuple's own method

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
            raise ValueError(f"--rate must be a positive number of Hz, got {args.rate}")
        if args.count is not None and args.count < 1:
            raise ValueError(f"-n must be 1 or more, got {args.count}")
        build_message(message_type(args.type), list(args.fields))  # the fields fit the type
        return cls(args.key, args.type, tuple(args.fields), args.rate, args.count)


def build(node: Node, config: PubConfig) -> Pub:
    key = absolute_key(config.key, node.drone)
    msg_type = message_type(config.type_name)
    carried = message_type_for(key)
    if carried is not None and carried is not msg_type:
        raise ValueError(f"{key} carries {carried.__name__}, not {config.type_name}")
    msg, given = build_message(msg_type, list(config.fields))
    return Pub(node, key, msg, given, config.rate_hz, config.limit)
