"""The report's figures (matplotlib, Agg): convergence curves like the paper's Figures 6 and 13,
box plots of path length like Figures 7, 10, 14 and 17, and maps of the best paths like Figures
5, 8, 11 and 15. Each function writes one PNG and returns nothing."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mission.experiments.records import RunRecord
from mission.experiments.stats import (
    convergence_band,
    convergence_band_by_evaluations,
    group_records,
    metric_values,
)
from mission.scenario import Scenario

COLORS = {"hho-pd": "tab:red", "hho": "tab:blue", "pso": "tab:green", "ssa": "tab:purple"}
DPI = 100
MAP_DPI = 80


@dataclass(frozen=True)
class BestPath:
    """The trajectories (one ``(M, 3)`` array per UAV, scenario units) of a group's lowest-cost
    run, for the maps."""

    protocol: str
    scenario: str
    uavs: int
    algorithm: str
    run_id: str
    cost: float
    trajectories: tuple[np.ndarray, ...]


def _color(algorithm: str, i: int) -> str:
    return COLORS.get(algorithm, f"C{i}")


def _grid(scenarios: Sequence[str], uav_counts: Sequence[int], scale: float = 1.0):
    fig, axes = plt.subplots(
        len(uav_counts),
        len(scenarios),
        figsize=(4.2 * len(scenarios) * scale, 3.4 * len(uav_counts) * scale),
        squeeze=False,
    )
    return fig, axes


def convergence_figure(
    records: Sequence[RunRecord],
    protocol: str,
    scenarios: Sequence[str],
    uav_counts: Sequence[int],
    algorithms: Sequence[str],
    path: Path | BinaryIO,
) -> None:
    """Mean best cost with the interquartile band, one panel per experiment: per iteration for
    the paper's protocol, per evaluation spent for equal budgets."""
    by_evaluations = protocol == "evaluations"
    groups = group_records(r for r in records if r.protocol == protocol)
    fig, axes = _grid(scenarios, uav_counts)
    for i, uavs in enumerate(uav_counts):
        for j, scenario in enumerate(scenarios):
            ax = axes[i][j]
            positive = True
            for k, alg in enumerate(algorithms):
                rs = groups.get((protocol, scenario, uavs, alg))
                if not rs:
                    continue
                curves = [r.convergence for r in rs]
                band = (
                    convergence_band_by_evaluations(curves, [r.evaluations for r in rs])
                    if by_evaluations
                    else convergence_band(curves)
                )
                positive &= bool(np.all(band.q25 > 0))
                c = _color(alg, k)
                ax.plot(band.x, band.mean, color=c, lw=1.4, label=alg.upper())
                ax.fill_between(band.x, band.q25, band.q75, color=c, alpha=0.18, lw=0)
            if positive:
                ax.set_yscale("log")
            ax.set_title(f"{scenario}, {uavs} UAV(s)", fontsize=9)
            ax.set_xlabel("evaluations" if by_evaluations else "iteration", fontsize=8)
            ax.set_ylabel("best cost", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"Convergence (mean, interquartile band), {protocol} protocol", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, format="png")
    plt.close(fig)


def length_boxplot_figure(
    records: Sequence[RunRecord],
    protocol: str,
    scenarios: Sequence[str],
    uav_counts: Sequence[int],
    algorithms: Sequence[str],
    path: Path | BinaryIO,
    metric: str = "length",
) -> None:
    """Box plots of the per-run mean path length (``metric = "length"``: planned; ``"flown"``:
    flown with BINN avoidance), one panel per experiment."""
    groups = group_records(r for r in records if r.protocol == protocol)
    fig, axes = _grid(scenarios, uav_counts)
    for i, uavs in enumerate(uav_counts):
        for j, scenario in enumerate(scenarios):
            ax = axes[i][j]
            present = [a for a in algorithms if (protocol, scenario, uavs, a) in groups]
            data = [metric_values(groups[(protocol, scenario, uavs, a)], metric) for a in present]
            if data:
                bp = ax.boxplot(data, patch_artist=True, showmeans=True, widths=0.6)
                for k, (box, alg) in enumerate(zip(bp["boxes"], present, strict=True)):
                    box.set_facecolor(_color(alg, k))
                    box.set_alpha(0.45)
                ax.set_xticks(range(1, len(present) + 1), [a.upper() for a in present], fontsize=8)
            ax.set_title(f"{scenario}, {uavs} UAV(s)", fontsize=9)
            ax.set_ylabel(
                f"mean {'flown ' if metric == 'flown' else ''}path length (km)", fontsize=8
            )
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3, axis="y")
    what = "Flown path length (BINN avoidance)" if metric == "flown" else "Path length"
    fig.suptitle(f"{what} over the runs (triangle: mean), {protocol} protocol", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, format="png")
    plt.close(fig)


def maps_figure(
    scenarios: Mapping[str, Scenario],
    uav_counts: Sequence[int],
    algorithms: Sequence[str],
    best: Mapping[tuple[str, int, str], BestPath],
    references: Mapping[tuple[str, int], Sequence[np.ndarray]],
    path: Path | BinaryIO,
) -> None:
    """Terrain contours, threat circles and obstacle sweeps with the best paths: one UAV: each
    algorithm's best path and the reference path (dotted); fleets: the best HHO-PD plan."""
    refs = list(scenarios)
    fig, axes = plt.subplots(
        len(refs), len(uav_counts), figsize=(5.6 * len(uav_counts), 3.9 * len(refs)), squeeze=False
    )
    for i, ref in enumerate(refs):
        sc = scenarios[ref]
        sx, sy, _ = sc.space.size
        xs, ys, z = sc.terrain_model().sample_grid(sx, sy, 2.0)
        for j, uavs in enumerate(uav_counts):
            ax = axes[i][j]
            ax.contourf(xs, ys, z, levels=12, cmap="YlOrBr", alpha=0.8)
            ax.contour(xs, ys, z, levels=12, colors="k", linewidths=0.2, alpha=0.4)
            for th in sc.threats:
                ax.add_patch(plt.Circle(th.center[:2], th.radius, color="tab:blue", alpha=0.3))
                ax.add_patch(plt.Circle(th.center[:2], th.radius, fill=False, color="navy", lw=0.8))
            for o in sc.obstacles:
                v = np.asarray(o.velocity[:2], float)
                axis = np.abs(v) > 0
                lo = np.where(axis, o.radius, o.start[:2])
                hi = np.where(axis, np.asarray((sx, sy)) - o.radius, o.start[:2])
                ax.plot([lo[0], hi[0]], [lo[1], hi[1]], color="k", ls=":", lw=1.0)
                ax.add_patch(plt.Circle(o.start[:2], o.radius, fill=False, color="k", lw=1.0))
            if uavs == 1:
                for k, alg in enumerate(algorithms):
                    b = best.get((ref, uavs, alg))
                    if b is not None:
                        t = b.trajectories[0]
                        ax.plot(t[:, 0], t[:, 1], color=_color(alg, k), lw=1.5, label=alg.upper())
                for t in references.get((ref, uavs), ()):
                    ax.plot(t[:, 0], t[:, 1], color="k", ls="--", lw=1.0, label="reference")
            else:
                b = best.get((ref, uavs, "hho-pd"))
                if b is not None:
                    for k, t in enumerate(b.trajectories):
                        ax.plot(
                            t[:, 0], t[:, 1], lw=1.2, color=plt.cm.tab10(k % 10), label=f"UAV {k}"
                        )
            start, goal = sc.uavs.start[0], sc.uavs.goal[0]
            ax.plot(*start[:2], "k^", ms=6)
            ax.plot(*goal[:2], "k*", ms=8)
            ax.set_xlim(0, sx)
            ax.set_ylim(0, sy)
            ax.set_aspect("equal")
            ax.set_title(f"{ref}, {uavs} UAV(s): best paths", fontsize=9)
            ax.tick_params(labelsize=7)
            ax.legend(fontsize=6, loc="upper right", ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=MAP_DPI, format="png")
    plt.close(fig)
