"""A fleet with ADS-B Out: every emulated vehicle's transponder is heard by the others'
receivers (``simlink --adsb-out``), as in a real fleet. The companion reads each vehicle's
address (``ADSB_ICAO_ID``) over the parameter protocol and takes none of those reports for an
obstacle -- without that, each would be a sphere of the obstacle radius around a neighbour --
while the scenario's moving obstacles are still heard and avoided."""

from __future__ import annotations

from tests.integration.flights import fly

VEHICLES = 3


def test_a_fleet_hearing_its_own_transponders_flies_as_without_them(tmp_path):
    flight = fly(
        tmp_path,
        scenario="paper:dynamic-1",
        autopilot="px4",
        speedup=5.0,
        vehicles=VEHICLES,
        simlink_extra=("--adsb-out",),
    )
    assert flight.exit_code == 0, flight.stdout[-3000:] + flight.stderr[-3000:]
    ours = {str(s): f"adsb:{0xF1EE00 + s:06X}" for s in range(1, VEHICLES + 1)}
    heard = flight.report["fleet_transponders"]
    assert heard["addresses"] == ours
    assert heard["dropped"] > 100 and heard["far"] == 0
    assert (
        "ADS-B of the fleet's transponders ignored: 1 F1EE01, 2 F1EE02, 3 F1EE03" in flight.stdout
    )
    obstacles = {o["id"] for o in flight.report["obstacles"]}
    assert not obstacles & set(ours.values()), obstacles
    assert {"adsb:C0FFE0", "adsb:C0FFE1"} <= obstacles  # the scenario's obstacles were heard
    reasons = {e["reason"] for v in flight.report["vehicles"] for e in v["avoidance_episodes"]}
    assert not any("F1EE" in r for r in reasons), reasons
    for judged, flown in zip(flight.referee["vehicles"], flight.report["vehicles"], strict=True):
        assert judged["collisions"] == [], (judged["sysid"], judged["collisions"])
        assert judged["reached_goal"] and flown["reached_goal"]
