"""The vehicle clock: time_boot_ms extrapolated at the measured rate, with a fake wall clock."""

from __future__ import annotations

import pytest

from companion.vehicle_clock import VehicleClock


class FakeWall:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def feed(
    clock: VehicleClock, wall: FakeWall, *, rate: float, seconds: float, boot_s: float
) -> float:
    """Samples every 1/30 wall s of a vehicle running ``rate`` times real time."""
    v = boot_s
    for _ in range(round(seconds * 30)):
        wall.t += 1 / 30
        v += rate / 30
        clock.observe(round(v * 1000))
    return v


@pytest.mark.parametrize("rate", [1.0, 5.0, 20.0])
def test_rate_and_extrapolation_follow_the_vehicle(rate: float) -> None:
    wall = FakeWall()
    clock = VehicleClock(wall=wall)
    assert not clock.synced and clock.rate == 1.0
    v = feed(clock, wall, rate=rate, seconds=3.0, boot_s=12.0)
    assert clock.synced
    assert clock.rate == pytest.approx(rate, rel=1e-3)
    assert clock.now() == pytest.approx(v, abs=1e-3)
    wall.t += 0.02  # between messages: extrapolated at the rate
    assert clock.now() == pytest.approx(v + 0.02 * rate, abs=1e-3)
    assert clock.wall_delay(1.0) == pytest.approx(1.0 / rate, rel=1e-3)
    assert clock.wall_delay(-3.0) == 0.0


def test_rate_adapts_when_the_emulator_slows_down() -> None:
    wall = FakeWall()
    clock = VehicleClock(wall=wall, window_s=1.0)
    v = feed(clock, wall, rate=10.0, seconds=2.0, boot_s=0.0)
    feed(clock, wall, rate=4.0, seconds=2.0, boot_s=v)
    assert clock.rate == pytest.approx(4.0, rel=0.05)


def test_now_never_goes_back_and_a_reboot_restarts() -> None:
    wall = FakeWall()
    clock = VehicleClock(wall=wall)
    v = feed(clock, wall, rate=10.0, seconds=1.0, boot_s=50.0)
    wall.t += 0.1
    ahead = clock.now()  # extrapolated 1 s ahead of the last sample
    clock.observe(round((v + 0.5) * 1000))  # the vehicle was slower than extrapolated
    assert clock.now() >= ahead
    clock.observe(round((v + 0.2) * 1000))  # a reordered older packet changes nothing
    assert clock.now() >= ahead
    clock.observe(1500)  # time_boot_ms restarted: the autopilot rebooted
    assert clock.reboots == 1
    assert clock.now() == pytest.approx(1.5, abs=1e-6)


def test_bad_options_name_the_field() -> None:
    with pytest.raises(ValueError, match="window_s"):
        VehicleClock(window_s=0)
    with pytest.raises(ValueError, match="min_rate"):
        VehicleClock(min_rate=2.0)
