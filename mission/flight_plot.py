"""Plot a flight report like the paper's Figures 11, 12, 15 and 16.

Left: the 2D map (terrain contours, threat zones, each UAV's global plan dashed and its flown
track solid, avoidance segments in red, every obstacle's sweep with its sphere drawn where it was
closest to a UAV). Right: the same in 3D over the terrain surface. Uses matplotlib's Agg backend;
:func:`plot_flight` writes a PNG.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from mission.scenario import Scenario

_UAV_COLOURS = plt.get_cmap("tab10").colors


def _avoidance_mask(track: np.ndarray, episodes: list[dict[str, Any]]) -> np.ndarray:
    """Per segment of the track: does it lie inside an avoidance episode?"""
    t_mid = 0.5 * (track[1:, 0] + track[:-1, 0])
    mask = np.zeros(len(t_mid), dtype=bool)
    for e in episodes:
        mask |= (t_mid >= e["start_t"]) & (t_mid <= e["end_t"])
    return mask


def _closest_moment(report: dict[str, Any], obstacle: dict[str, Any]) -> np.ndarray | None:
    """Where the obstacle was when it came closest to any UAV (for drawing its sphere)."""
    track = np.asarray(obstacle["track"])
    best, where = np.inf, None
    for u in report["uavs"]:
        ut = np.asarray(u["track"])
        times = ut[:, 0]
        inside = (times >= track[0, 0]) & (times <= track[-1, 0])
        if not inside.any():
            continue
        ob = np.stack([np.interp(times[inside], track[:, 0], track[:, c]) for c in (1, 2, 3)], -1)
        d = np.linalg.norm(ut[inside, 1:4] - ob, axis=1)
        i = int(np.argmin(d))
        if d[i] < best:
            best, where = d[i], ob[i]
    return where


def plot_flight(report: dict[str, Any], scenario: Scenario, path: str | Path) -> None:
    """Draw ``report`` (as written by :func:`mission.flight_report.flight_report`) over
    ``scenario`` and save it as a PNG at ``path``."""
    sx, sy, sz = scenario.space.size
    xs, ys, zz = scenario.terrain_model().sample_grid(sx, sy, max(sx, sy) / 150.0)
    fig = plt.figure(figsize=(16, 6.5))
    ax2 = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")

    ax2.contourf(xs, ys, zz, levels=14, cmap="terrain", alpha=0.55)
    ax2.contour(xs, ys, zz, levels=14, colors="k", linewidths=0.3, alpha=0.4)
    stride = max(1, len(xs) // 60)
    ax3.plot_surface(
        *np.meshgrid(xs[::stride], ys[::stride]),
        zz[::stride, ::stride],
        cmap="terrain",
        alpha=0.45,
        linewidth=0,
    )
    theta = np.linspace(0, 2 * np.pi, 60)
    for th in scenario.threats:
        cx, cy, cz = th.center
        ax2.fill(
            cx + th.radius * np.cos(theta),
            cy + th.radius * np.sin(theta),
            color="tab:blue",
            alpha=0.25,
        )
        u, v = np.meshgrid(theta, np.linspace(0, np.pi / 2, 12))
        ax3.plot_wireframe(
            cx + th.radius * np.cos(u) * np.cos(v),
            cy + th.radius * np.sin(u) * np.cos(v),
            cz + th.radius * np.sin(v),
            color="tab:blue",
            alpha=0.25,
            linewidth=0.5,
        )

    for ob in report["obstacles"]:
        track = np.asarray(ob["track"])
        ax2.plot(track[:, 1], track[:, 2], color="dimgray", lw=1.0, ls=":", alpha=0.8)
        ax3.plot(track[:, 1], track[:, 2], track[:, 3], color="dimgray", lw=1.0, ls=":")
        where = _closest_moment(report, ob)
        if where is not None:
            r = ob["radius"]
            ax2.fill(
                where[0] + r * np.cos(theta), where[1] + r * np.sin(theta), color="k", alpha=0.18
            )
            ax2.annotate(f"obstacle {ob['id']}", where[:2], fontsize=8, ha="center")
            u, v = np.meshgrid(theta, np.linspace(-np.pi / 2, np.pi / 2, 12))
            ax3.plot_wireframe(
                where[0] + r * np.cos(u) * np.cos(v),
                where[1] + r * np.sin(u) * np.cos(v),
                where[2] + r * np.sin(v),
                color="k",
                alpha=0.2,
                linewidth=0.4,
            )

    for i, u in enumerate(report["uavs"]):
        colour = _UAV_COLOURS[i % len(_UAV_COLOURS)]
        plan = np.asarray(u["global_path"])
        track = np.asarray(u["track"])
        ax2.plot(plan[:, 0], plan[:, 1], color=colour, lw=1.0, ls="--", alpha=0.8)
        ax3.plot(plan[:, 0], plan[:, 1], plan[:, 2], color=colour, lw=0.8, ls="--", alpha=0.8)
        ax2.plot(track[:, 1], track[:, 2], color=colour, lw=1.6, label=f"UAV {u['id']}")
        ax3.plot(track[:, 1], track[:, 2], track[:, 3], color=colour, lw=1.6)
        mask = _avoidance_mask(track, u["avoidance_episodes"])
        for seg in np.flatnonzero(mask):
            ax2.plot(track[seg : seg + 2, 1], track[seg : seg + 2, 2], color="red", lw=2.6)
            ax3.plot(
                track[seg : seg + 2, 1],
                track[seg : seg + 2, 2],
                track[seg : seg + 2, 3],
                color="red",
                lw=2.6,
            )
        for c in u["collisions"]:
            hit = track[np.argmin(np.abs(track[:, 0] - c["start_t"]))]
            ax2.plot(hit[1], hit[2], "kx", ms=9, mew=2)
    starts = np.array([np.asarray(u["track"])[0, 1:4] for u in report["uavs"]])
    goals = np.array([np.asarray(u["global_path"])[-1] for u in report["uavs"]])
    for ax in (ax2,):
        ax.plot(starts[:, 0], starts[:, 1], "g^", ms=8, label="start")
        ax.plot(goals[:, 0], goals[:, 1], "r*", ms=11, label="goal")
    ax2.plot([], [], color="red", lw=2.6, label=f"avoidance ({report.get('avoidance', 'local')})")
    ax2.plot([], [], color="dimgray", ls=":", label="obstacle sweep")
    ax2.set_xlim(0, sx)
    ax2.set_ylim(0, sy)
    ax2.set_aspect("equal")
    ax2.set_xlabel("x (east)")
    ax2.set_ylabel("y (north)")
    ax2.legend(loc="upper right", fontsize=7)
    summary = report.get("summary", {})
    ax2.set_title(
        f"{report.get('scenario', '')}: {summary.get('reached_goal', '?')}/{len(report['uavs'])} reached goal, "
        f"{summary.get('collisions', '?')} collisions, {summary.get('avoidance_episodes', '?')} avoidance episodes",
        fontsize=9,
    )
    ax3.set_xlim(0, sx)
    ax3.set_ylim(0, sy)
    ax3.set_zlim(0, sz)
    ax3.set_box_aspect((sx, sy, sz * 2.5))
    ax3.set_xlabel("x")
    ax3.set_ylabel("y")
    ax3.set_zlabel("z")
    ax3.view_init(elev=35, azim=-115)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
