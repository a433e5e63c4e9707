"""The flight controller's clock as one monotonic time line for a whole flight log: each
sample's header time, unwrapped and continued across a reboot; a time stamp that jumps away
from the others alone is refused."""

from __future__ import annotations

from pidrone.services.estimator_base import MAX_GAP_S
from pidrone.services.hardware.mavlink_clock import JUMP_TOLERANCE_US, wrapped_step
from pidrone.services.hardware.mavlink_imu import BadSample

# A reboot in a log without arrival times (DataFlash): leave a gap estimators start over at.
REBOOT_GAP_US = round((MAX_GAP_S + 1.0) * 1e6)

MAX_FC_US = 1 << 53  # ~285 years since boot: a larger time is a corrupt record, not a clock


class TimeOutOfLine(BadSample):
    """A sample whose time stamp jumps away from the rest of the log, alone."""


class FcTimeline:
    """The flight controller's clock as one monotonic time line for a whole log, in µs.

    A header time is the FC's own time since boot, as its messages carry it (``time_usec``,
    ``time_boot_ms`` × 1000, DataFlash ``TimeUS``): one clock, whatever the field. Each field is
    unwrapped by its modulus (``wrap_us``; time_boot_ms wraps after ~49.7 days), and the first
    sample of a field is placed on the boot's time line that the others already set.

    The FC's time jumps when it goes back by more than ``JUMP_TOLERANCE_US``, or forward by that
    much more than the arrival times advanced (a ``.tlog`` has them; a DataFlash log does not,
    and there any step forward beyond the tolerance counts). A jump is believed only when the
    next sample agrees with it; a sample that jumps alone has a corrupt time stamp and raises
    ``TimeOutOfLine`` (counted in ``out_of_line``). A jump back is a reboot: the new boot's
    times continue after the old ones, later by the arrival-time gap, or by ``REBOOT_GAP_US``
    without arrival times, so that estimators start over. A jump forward in a log without
    arrival times is a pause in logging, kept as it is.

    Unlike ``mavlink_clock.FcClock`` (the live bridge's), nothing is mapped onto another clock
    and no sample waits for a warm-up: an offline log has no "now" to map onto.
    """

    def __init__(self, reboot_gap_us: int = REBOOT_GAP_US) -> None:
        self.reboot_gap_us = reboot_gap_us
        self.reboots = 0
        self.out_of_line = 0
        self._fields: dict[int | None, tuple[int, int]] = {}  # wrap -> (last raw, unwrapped)
        self._offset = 0  # header time − FC time, in this boot
        self._latest_fc: int | None = None  # the latest FC time of this boot...
        self._latest_arrival: int | None = None  # ...and when it arrived
        self._latest_utime = 0
        self._jumped_to: int | None = None  # FC time of a sample that jumped, awaiting the next

    def stamp(self, fc_us: int, wrap_us: int | None = None, arrival_us: int | None = None) -> int:
        """The header time of a sample taken at FC time ``fc_us`` (as sent, µs), which arrived
        at ``arrival_us`` (µs on the recorder's clock; None when the log has none)."""
        if not 0 <= fc_us < MAX_FC_US:
            self.out_of_line += 1
            raise TimeOutOfLine(f"time stamp {fc_us} µs is no time since boot")
        fc = self._unwrap(fc_us, wrap_us)
        jump = self._jump(fc, arrival_us)
        if jump:
            if self._jumped_to is None or abs(fc - self._jumped_to) > JUMP_TOLERANCE_US:
                self._jumped_to = fc
                self.out_of_line += 1
                raise TimeOutOfLine(f"time stamp jumps {jump} of the others")
            self.out_of_line -= 1  # the sample before was the new clock's first, not corrupt
            if jump == "back" or arrival_us is not None:
                gap = self._restart(arrival_us)
                fc = self._unwrap(fc_us, wrap_us)
                self._offset = self._latest_utime + gap - fc
        self._jumped_to = None
        self._fields[wrap_us] = (fc_us, fc)
        if self._latest_fc is None or fc > self._latest_fc:
            self._latest_fc, self._latest_arrival = fc, arrival_us
        utime = fc + self._offset
        self._latest_utime = max(self._latest_utime, utime)
        return utime

    def _restart(self, arrival_us: int | None) -> int:
        """Forget this boot's clock; returns how long after the latest header time the new
        one's first sample comes (µs)."""
        self.reboots += 1
        gap = self.reboot_gap_us
        if arrival_us is not None and self._latest_arrival is not None:
            gap = max(arrival_us - self._latest_arrival, 1)
        self._fields.clear()
        self._latest_fc = None
        return gap

    def _unwrap(self, raw: int, wrap: int | None) -> int:
        """The unwrapped FC time of ``raw`` (nothing is remembered: ``stamp`` commits)."""
        state = self._fields.get(wrap)
        if state is None:
            if wrap is None or self._latest_fc is None:
                return raw
            return raw + round((self._latest_fc - raw) / wrap) * wrap
        last_raw, last_fc = state
        return last_fc + wrapped_step(raw, last_raw, wrap)

    def _jump(self, fc: int, arrival_us: int | None) -> str:
        """ "back" or "ahead" when ``fc`` leaves the time line, else ""."""
        if self._latest_fc is None:
            return ""
        step = fc - self._latest_fc
        if step < -JUMP_TOLERANCE_US:
            return "back"
        allowed = JUMP_TOLERANCE_US
        if arrival_us is not None and self._latest_arrival is not None:
            # A recorder's clock stepped back (NTP) must not look like time racing ahead.
            allowed += max(arrival_us - self._latest_arrival, 0)
        return "ahead" if step > allowed else ""
