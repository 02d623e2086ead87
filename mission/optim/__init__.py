"""Population-based optimizers behind one interface: HHO-PD, HHO, PSO and SSA.

>>> import numpy as np
>>> from mission.optim import make_optimizer, Termination
>>> opt = make_optimizer("hho-pd", k=6)
>>> res = opt.minimize(lambda x: (x**2).sum(axis=1), -np.ones(3), np.ones(3),
...                    population=10, termination=Termination(max_iterations=20),
...                    rng=np.random.default_rng(1))
>>> res.iterations, res.stop_reason.value
(20, 'iterations')

See ``docs/optimizers.md`` for every convention and the measured figures.
"""

from mission.optim.base import (
    Objective,
    Optimizer,
    OptimizeResult,
    Run,
    StopReason,
    Termination,
    horizon,
)
from mission.optim.hho import HHO, HHOPD, HHOParams, HHOPDParams, hho_energy, hho_pd_energy
from mission.optim.pso import PSO, PSOParams
from mission.optim.registry import ALGORITHMS, make_optimizer
from mission.optim.ssa import SSA, SSAParams

__all__ = [
    "ALGORITHMS",
    "HHO",
    "HHOPD",
    "PSO",
    "SSA",
    "HHOPDParams",
    "HHOParams",
    "Objective",
    "OptimizeResult",
    "Optimizer",
    "PSOParams",
    "Run",
    "SSAParams",
    "StopReason",
    "Termination",
    "hho_energy",
    "hho_pd_energy",
    "horizon",
    "make_optimizer",
]
