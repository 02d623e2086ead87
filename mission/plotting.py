"""Figures of a plan, like the paper's Figures 5, 8 and 9: a 2D contour map with the threat
circles and the paths, a 3D view of the terrain and the paths, and the convergence curve.

Uses matplotlib's object API with the Agg canvas (no pyplot, no display needed).
"""

from __future__ import annotations

import io

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mission.planning import Plan

TERRAIN_CELL = 1.0
"""Grid spacing (units) of the terrain drawn in the figures."""

UAV_COLORS = ("black", "tab:purple", "tab:orange", "tab:cyan", "tab:pink", "tab:olive", "navy")


def plan_figure(plan: Plan) -> Figure:
    """A three-panel figure: map, 3D view, convergence."""
    s = plan.scenario
    size_x, size_y, size_z = s.space.size
    xs, ys, ground = s.terrain_model().sample_grid(size_x, size_y, TERRAIN_CELL)
    fig = Figure(figsize=(17.0, 5.2), layout="constrained")
    FigureCanvasAgg(fig)
    colors = [UAV_COLORS[i % len(UAV_COLORS)] for i in range(len(plan.uavs))]

    grid = fig.add_gridspec(1, 3, width_ratios=(1.15, 1.15, 0.8), wspace=0.08)
    ax = fig.add_subplot(grid[0, 0])
    levels = np.linspace(float(ground.min()), float(ground.max()), 12)
    contour = ax.contourf(xs, ys, ground, levels=levels, cmap="terrain", alpha=0.85)
    ax.contour(xs, ys, ground, levels=levels, colors="k", linewidths=0.3, alpha=0.5)
    fig.colorbar(contour, ax=ax, shrink=0.8, label="terrain height")
    for i, th in enumerate(s.threats):
        circle = _circle(th.center, th.radius)
        ax.fill(circle[0], circle[1], color="tab:red", alpha=0.22, lw=0)
        ax.plot(circle[0], circle[1], color="tab:red", lw=1.2, label="threat" if i == 0 else None)
    for u, c in zip(plan.uavs, colors, strict=True):
        ax.plot(u.trajectory[:, 0], u.trajectory[:, 1], color=c, lw=1.6, label=f"UAV {u.id}")
        ax.plot(u.waypoints[1:-1, 0], u.waypoints[1:-1, 1], "o", color=c, ms=3)
    starts = np.array([u.waypoints[0] for u in plan.uavs])
    goals = np.array([u.waypoints[-1] for u in plan.uavs])
    ax.plot(starts[:, 0], starts[:, 1], "^", color="lime", mec="k", ms=7, label="start")
    ax.plot(goals[:, 0], goals[:, 1], "*", color="gold", mec="k", ms=11, label="goal")
    ax.set(xlim=(0, size_x), ylim=(0, size_y), xlabel="x (east)", ylabel="y (north)")
    ax.set_aspect("equal")
    ax.set_title(f"{s.name}: map")
    ax.legend(loc="upper left", fontsize=7, ncols=2)

    ax3 = fig.add_subplot(grid[0, 1], projection="3d")
    step = max(1, round(3.0 / TERRAIN_CELL))
    gx, gy = np.meshgrid(xs[::step], ys[::step])
    ax3.plot_surface(gx, gy, ground[::step, ::step], cmap="terrain", alpha=0.55, lw=0)
    for th in s.threats:
        hx, hy, hz = _hemisphere(th.center, th.radius)
        ax3.plot_wireframe(hx, hy, hz, color="tab:red", lw=0.4, alpha=0.5)
    for u, c in zip(plan.uavs, colors, strict=True):
        t = u.trajectory
        ax3.plot(t[:, 0], t[:, 1], t[:, 2], color=c, lw=1.8)
    ax3.set(xlim=(0, size_x), ylim=(0, size_y), zlim=(0, size_z))
    ax3.set_zticks([0.0, size_z / 2.0, size_z])
    ax3.tick_params(labelsize=7)
    ax3.set(xlabel="x", ylabel="y", zlabel="z")
    ax3.set_box_aspect((size_x, size_y, 2.0 * size_z))
    ax3.view_init(elev=35, azim=-60)
    ax3.set_title("3D view")

    axc = fig.add_subplot(grid[0, 2])
    its = np.arange(1, len(plan.convergence) + 1)
    axc.plot(its, plan.convergence, color="C3", lw=1.6)
    axc.set(
        xlabel="iteration", ylabel="best cost" + (" (sum over UAVs)" if len(plan.uavs) > 1 else "")
    )
    if len(plan.convergence) and plan.convergence.min() > 0:
        axc.set_yscale("log")
    axc.grid(True, which="both", alpha=0.3)
    verdict = "feasible" if plan.feasible else "INFEASIBLE"
    axc.set_title(f"{plan.algorithm}, seed {plan.seed}: {verdict}")
    return fig


def plan_png(plan: Plan, dpi: int = 110) -> bytes:
    """The figure of :func:`plan_figure` as PNG bytes."""
    buf = io.BytesIO()
    plan_figure(plan).savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _circle(center: tuple[float, float, float], radius: float) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, 90)
    return np.array([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])


def _hemisphere(
    center: tuple[float, float, float], radius: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    az, el = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi / 2, 8))
    return (
        center[0] + radius * np.cos(el) * np.cos(az),
        center[1] + radius * np.cos(el) * np.sin(az),
        center[2] + radius * np.sin(el),
    )
