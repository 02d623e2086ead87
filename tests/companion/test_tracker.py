"""The obstacle tracker: insert/refresh by id from several sources, staleness, prediction."""

from __future__ import annotations

import numpy as np
import pytest

from companion.tracker import ObstacleTracker


def test_same_id_from_two_sources_is_one_obstacle_and_the_newest_wins() -> None:
    tr = ObstacleTracker()
    assert tr.update("adsb:C0FFE0", "adsb", 10.0, [0, 0, 5], [1, 0, 0], 8.0)
    assert tr.update("adsb:C0FFE0", "mqtt", 10.5, [0.6, 0, 5], [1.2, 0, 0], 7.5)
    assert len(tr) == 1
    track = tr.get("adsb:C0FFE0")
    assert track.source == "mqtt" and track.sources == {"adsb", "mqtt"}
    assert track.radius == 7.5
    # An older observation (a slower feed) does not roll the state back.
    assert not tr.update("adsb:C0FFE0", "adsb", 10.2, [99, 0, 5], [0, 0, 0], 8.0)
    assert tr.stats.out_of_order == 1
    assert np.allclose(tr.get("adsb:C0FFE0").position, [0.6, 0, 5])


def test_obstacles_are_predicted_at_constant_velocity_and_go_stale() -> None:
    tr = ObstacleTracker(stale_after_s=3.0, source_stale_after_s={"range": 1.0})
    tr.update("a", "adsb", 0.0, [0, 0, 0], [2, 0, 0], 1.0)
    tr.update("b", "range", 0.0, [5, 5, 0], [0, 0, 0], 0.5)
    obs, ids = tr.obstacles(0.5)
    assert ids == ["a", "b"]
    assert np.allclose(obs.positions[0], [1.0, 0, 0]) and np.allclose(obs.radii, [1.0, 0.5])
    _, ids = tr.obstacles(2.0)  # the range track is past its 1 s timeout
    assert ids == ["a"] and tr.stats.expired == 1
    _, ids = tr.obstacles(3.5)
    assert ids == [] and len(tr) == 0
    tr.update("c", "adsb", 4.0, [0, 0, 0], [0, 0, 0], 1.0)
    obs, ids = tr.obstacles(4.0, exclude={"c"})
    assert ids == [] and len(obs) == 0


def test_version_counts_changes_and_the_table_is_bounded() -> None:
    tr = ObstacleTracker(max_tracks=2)
    v0 = tr.version
    tr.update("a", "s", 0.0, [0, 0, 0], [0, 0, 0], 1.0)
    tr.update("b", "s", 0.0, [0, 0, 0], [0, 0, 0], 1.0)
    assert not tr.update("c", "s", 0.0, [0, 0, 0], [0, 0, 0], 1.0)
    assert tr.stats.refused_full == 1 and "c" not in tr
    assert tr.update("a", "s", 1.0, [0, 0, 0], [0, 0, 0], 1.0)  # refreshing is always allowed
    assert tr.version == v0 + 3
    assert tr.remove("a") and not tr.remove("a")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("", "s", 0.0, [0, 0, 0], [0, 0, 0], 1.0), "track_id"),
        (("x", "s", 0.0, [0, 0], [0, 0, 0], 1.0), "3 finite"),
        (("x", "s", 0.0, [0, 0, np.nan], [0, 0, 0], 1.0), "3 finite"),
        (("x", "s", 0.0, [0, 0, 0], [0, 0, 0], 0.0), "radius"),
        (("x", "s", np.inf, [0, 0, 0], [0, 0, 0], 1.0), "time_s"),
    ],
)
def test_malformed_observations_are_refused(args, message) -> None:
    with pytest.raises(ValueError, match=message):
        ObstacleTracker().update(*args)


def test_bad_options() -> None:
    with pytest.raises(ValueError, match="stale"):
        ObstacleTracker(stale_after_s=0)
    with pytest.raises(ValueError, match="max_tracks"):
        ObstacleTracker(max_tracks=0)
