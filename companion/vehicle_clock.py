"""The vehicle's clock: ``time_boot_ms`` extrapolated between messages at the measured rate.

The emulator may run faster than real time (``simlink --speedup S``), and a real autopilot's
failsafes (PX4's offboard loss after ``COM_OF_LOSS_T``, ArduPilot's guided timeouts) count in its
own time. So everything the avoidance supervisor schedules -- the setpoint stream, the BINN
update period, the obstacle tracks' staleness -- is in *vehicle seconds*: the latest
``time_boot_ms`` received, plus the wall time since then times the measured rate (vehicle seconds
per wall second, ``S`` for the emulator, 1 for a real vehicle). The rate is the slope between the
oldest and the newest sample of the last ``window_s`` wall seconds.

A ``time_boot_ms`` that goes back by more than ``reboot_jump_s`` means the autopilot rebooted:
the clock starts over from the new value (it never runs backwards for its readers:
:meth:`VehicleClock.now` is monotonic).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable


class VehicleClock:
    """Vehicle time from ``time_boot_ms`` samples; see the module docstring.

    ``wall`` gives monotonic wall seconds (default ``time.monotonic``); ``window_s`` is the wall
    span over which the rate is measured; ``min_rate``/``max_rate`` bound the estimate (a
    burst of queued messages must not make the clock race).
    """

    def __init__(
        self,
        *,
        wall: Callable[[], float] = time.monotonic,
        window_s: float = 2.0,
        min_rate: float = 0.01,
        max_rate: float = 1000.0,
        reboot_jump_s: float = 1.0,
    ) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"window_s must be positive, got {window_s!r}")
        if not (0 < min_rate <= 1.0 <= max_rate):
            raise ValueError(f"need 0 < min_rate <= 1 <= max_rate, got {min_rate}, {max_rate}")
        if not reboot_jump_s > 0:
            raise ValueError(f"reboot_jump_s must be positive, got {reboot_jump_s!r}")
        self.wall = wall
        self.window_s = window_s
        self.min_rate = min_rate
        self.max_rate = max_rate
        self.reboot_jump_s = reboot_jump_s
        self._samples: deque[tuple[float, float]] = deque()  # (wall s, vehicle s)
        self._rate = 1.0
        self._last_out = -math.inf
        self.reboots = 0

    @property
    def synced(self) -> bool:
        """True once a ``time_boot_ms`` has been seen."""
        return bool(self._samples)

    @property
    def rate(self) -> float:
        """Measured vehicle seconds per wall second (1.0 until two samples are apart)."""
        return self._rate

    def observe(self, time_boot_ms: int, wall_s: float | None = None) -> None:
        """Take in a ``time_boot_ms`` received at wall time ``wall_s`` (default now)."""
        w = self.wall() if wall_s is None else wall_s
        v = time_boot_ms / 1000.0
        if self._samples and v < self._samples[-1][1] - self.reboot_jump_s:
            self._samples.clear()
            self._last_out = -math.inf
            self.reboots += 1
        if self._samples and v < self._samples[-1][1]:
            return  # reordered packet: older than what we know
        self._samples.append((w, v))
        while len(self._samples) > 2 and w - self._samples[0][0] > self.window_s:
            self._samples.popleft()
        w0, v0 = self._samples[0]
        if w - w0 >= 0.05 * self.window_s and v > v0:
            self._rate = min(max((v - v0) / (w - w0), self.min_rate), self.max_rate)

    def now(self, wall_s: float | None = None) -> float:
        """Vehicle seconds at wall time ``wall_s`` (default now); before any sample, wall time.

        Monotonic: never less than a value returned before (since the last reboot)."""
        w = self.wall() if wall_s is None else wall_s
        if not self._samples:
            return w
        w_last, v_last = self._samples[-1]
        value = v_last + self._rate * (w - w_last)
        if value < self._last_out:
            return self._last_out
        self._last_out = value
        return value

    def wall_delay(self, vehicle_s: float) -> float:
        """Wall seconds that ``vehicle_s`` vehicle seconds take at the current rate (>= 0)."""
        return max(vehicle_s, 0.0) / self._rate
