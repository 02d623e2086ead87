"""Algorithm names and the factory the CLI and the planner use."""

from __future__ import annotations

from typing import Any

from mission.optim.base import Optimizer
from mission.optim.hho import HHO, HHOPD
from mission.optim.pso import PSO
from mission.optim.ssa import SSA

_CLASSES: dict[str, type[Optimizer]] = {cls.name: cls for cls in (HHOPD, HHO, PSO, SSA)}

ALGORITHMS: tuple[str, ...] = tuple(_CLASSES)
"""Every optimizer name, the paper's proposal first: ``("hho-pd", "hho", "pso", "ssa")``."""


def make_optimizer(name: str, **params: Any) -> Optimizer:
    """The optimizer called ``name`` with keyword hyper-parameters (defaults for the rest).

    Raises:
        ValueError: unknown algorithm name, unknown hyper-parameter name or invalid value.
    """
    try:
        cls = _CLASSES[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown algorithm {name!r}; choose one of {', '.join(ALGORITHMS)}"
        ) from None
    return cls(**params)
