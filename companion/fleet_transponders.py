"""Which ADS-B reports are the fleet's own transponders.

A fleet whose vehicles carry ADS-B Out hears itself: every vehicle's receiver reports the others
(``ADSB_VEHICLE``), a ground receiver's feed reports them all. Those reports are not obstacles --
the vehicles are known from their own telemetry and avoided as the fleet -- but taken for
obstacles each would be a sphere of the obstacle radius (8 units, 40 m in the demo) around a
neighbour, and the fleet would dodge itself all the way.

The companion reads every vehicle's transponder address from its autopilot (``ADSB_ICAO_ID``,
the same name on PX4 and ArduPilot; :func:`companion.fleet_setup.read_transponders`). A report
under one of those addresses is the vehicle's own when it is also where the vehicle is and moves
as it moves: at the report's time within ``gate_m`` horizontally and ``gate_z_m`` vertically of
the vehicle's position (extrapolated from its last report), its velocity within
``speed_gate_m_s``. The gates allow for a transponder's own GNSS, ADS-B's barometric altitudes
and a report's age; the check is there because addresses are not unique in practice (PX4 ships
every vehicle with the same default, 0x123ABC): another drone with our vehicle's address far
from our vehicle is an obstacle like any other (counted in ``far``, logged once). Until a
vehicle's first position has come (the first second of a flight) a report under its address is
taken for its own (``unplaced``): a neighbour's transponder must not become an obstacle among
the vehicles waiting on the ground.

Frames: scenario ENU units and units/s (the gates are converted with ``unit_m``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Hashable, Mapping
from dataclasses import asdict, dataclass

import numpy as np

from companion.obstacle_feeds import adsb_track_id
from companion.tracker import Observation

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TransponderGates:
    """How close (metres, m/s) a report must be to a vehicle to be its transponder's."""

    gate_m: float = 30.0
    gate_z_m: float = 30.0
    speed_gate_m_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("gate_m", "gate_z_m", "speed_gate_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value!r}")


@dataclass
class TransponderStats:
    dropped: int = 0
    """Reports taken for a fleet vehicle's transponder (no obstacles)."""
    far: int = 0
    """Reports under a fleet vehicle's address away from that vehicle (obstacles)."""
    unplaced: int = 0
    """Reports under the address of a vehicle whose position is not known yet (dropped)."""


VehicleStates = Mapping[Hashable, tuple[np.ndarray, np.ndarray]]
"""Fleet vehicle (a system id; another companion's: its track id) -> (position (3,) units,
velocity (3,) units/s) at a report's time."""


class FleetTransponders:
    """Recognizes the fleet's own ADS-B transponders (module docstring).

    ``unit_m``: metres per scenario unit.
    """

    def __init__(self, unit_m: float, gates: TransponderGates | None = None) -> None:
        if not (math.isfinite(unit_m) and unit_m > 0):
            raise ValueError(f"unit_m must be positive, got {unit_m!r}")
        self.gates = gates or TransponderGates()
        self._gate_xy = self.gates.gate_m / unit_m
        self._gate_z = self.gates.gate_z_m / unit_m
        self._speed_gate = self.gates.speed_gate_m_s / unit_m
        self.addresses: dict[Hashable, int] = {}
        """Fleet vehicle -> its transponder's ICAO address."""
        self._vehicles: dict[str, list[Hashable]] = {}
        self._warned: set[str] = set()
        self.stats = TransponderStats()

    def set_address(self, vehicle: Hashable, icao_address: int) -> None:
        """``vehicle``'s transponder transmits ``icao_address`` (24 bits)."""
        if not 0 < icao_address <= 0xFFFFFF:
            raise ValueError(f"an ICAO address has 24 bits and is not 0, got {icao_address!r}")
        if self.addresses.get(vehicle) == icao_address:
            return
        self.forget(vehicle)
        self.addresses[vehicle] = icao_address
        self._vehicles.setdefault(adsb_track_id(icao_address), []).append(vehicle)

    def forget(self, vehicle: Hashable) -> None:
        """``vehicle`` has no known transponder (any more)."""
        old = self.addresses.pop(vehicle, None)
        if old is not None:
            self._vehicles[adsb_track_id(old)].remove(vehicle)

    def claims(self, track_id: str) -> bool:
        """Is ``track_id`` the ADS-B id of a transponder of the fleet (wherever it is)?"""
        return bool(self._vehicles.get(track_id))

    def owner(self, obs: Observation, fleet: VehicleStates) -> Hashable | None:
        """The fleet vehicle whose transponder sent ``obs``, or None: an obstacle."""
        vehicles = self._vehicles.get(obs.track_id)
        if not vehicles:
            return None
        for vehicle in vehicles:
            if vehicle in fleet and self._fits(obs, *fleet[vehicle]):
                self.stats.dropped += 1
                return vehicle
        unplaced = [v for v in vehicles if v not in fleet]
        if unplaced:
            self.stats.unplaced += 1
            return unplaced[0]
        self.stats.far += 1
        if obs.track_id not in self._warned:
            self._warned.add(obs.track_id)
            log.warning(
                "%s has the address of the transponder of %s but is not where it is: taken"
                " for an obstacle", obs.track_id, " or ".join(map(str, vehicles)),
            )  # fmt: skip
        return None

    def _fits(self, obs: Observation, position: np.ndarray, velocity: np.ndarray) -> bool:
        offset = obs.position - position
        return (
            math.hypot(offset[0], offset[1]) <= self._gate_xy
            and abs(offset[2]) <= self._gate_z
            and float(np.linalg.norm(obs.velocity - velocity)) <= self._speed_gate
        )

    def report(self) -> dict:
        """The ``fleet_transponders`` section of the flight report."""
        return {
            "addresses": {
                str(v): adsb_track_id(a) for v, a in sorted(self.addresses.items(), key=str)
            },
            **asdict(self.stats),
        }
