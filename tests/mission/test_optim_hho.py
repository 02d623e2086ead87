"""HHO and HHO-PD at equation level: energy schedules, Levy flight, branch selection by |E|."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.optim import HHO, HHOPD, Termination, hho_energy, hho_pd_energy
from mission.optim.base import Run
from mission.optim.hho import levy_flight, levy_sigma

T = 200
E0 = np.linspace(-1.0, 1.0, 21)


def test_hho_energy_is_linear_decline():
    assert np.allclose(hho_energy(E0, 0, T), 2 * E0)
    assert np.allclose(hho_energy(E0, T / 2, T), E0)
    assert np.allclose(hho_energy(E0, T, T), 0.0)
    t = np.arange(T)
    assert np.allclose(hho_energy(0.7, t, T), 1.4 * (1 - t / T))


@pytest.mark.parametrize("k", [0, 1, 6, 10])
def test_hho_pd_energy_endpoints_and_bound(k):
    assert np.allclose(hho_pd_energy(E0, 0, T, k), 2 * E0)
    assert np.allclose(hho_pd_energy(E0, T, T, k), 0.0, atol=1e-12)
    for t in range(T + 1):
        e = hho_pd_energy(E0, t, T, k)
        assert np.all(np.abs(e) <= 2 * np.abs(E0) * (1 - t / T) + 1e-12)
        assert np.all(np.abs(e) <= 2.0)


@pytest.mark.parametrize("k", [0, 1, 6])
def test_hho_pd_cosine_factor_zeros_and_period(k):
    def factor(s: float) -> float:  # E / (2 E0 (1 - s)) at s = t / T
        return hho_pd_energy(1.0, s * T, T, k) / hho_energy(1.0, s * T, T)

    # Zeros at t/T = (2m + 1) / (4k + 1), m = 0 .. 2k - 1 (m = 2k is t = T itself).
    zeros = [(2 * m + 1) / (4 * k + 1) for m in range(2 * k)]
    for s in zeros:
        assert abs(hho_pd_energy(1.0, s * T, T, k)) < 1e-9
    # The factor is cos((2k + 1/2) pi t/T): period 4 / (4k + 1) in t/T, value 1 at t = 0.
    period = 4 / (4 * k + 1)
    for s in np.linspace(0.0, 1.0 - period, 7, endpoint=False) if period < 1 else []:
        assert factor(s + period) == pytest.approx(factor(s), abs=1e-9)
    assert factor(0.0) == pytest.approx(1.0)
    # Between zeros the sign alternates: 2k + 1 sign changes over [0, 1).
    s = np.linspace(0.0, 0.999, 20001)
    signs = np.sign(hho_pd_energy(1.0, s * T, T, k))
    assert np.count_nonzero(np.diff(signs[signs != 0])) == 2 * k


def test_paper_k6_has_thirteen_lobes_and_k_is_configurable():
    assert HHOPD().params.k == 6
    opt = HHOPD(k=2)
    assert opt.energy(np.array([1.0]), 20, 100) == pytest.approx(
        2 * 0.8 * math.cos(4.5 * math.pi * 0.2)
    )
    with pytest.raises(ValueError, match="k must be an integer"):
        HHOPD(k=1.5)


def test_levy_sigma_and_flight_follow_mantegna():
    # sigma for beta = 1.5 (Eq. 21), a value quoted across the Levy flight literature.
    assert levy_sigma(1.5) == pytest.approx(0.6965745, rel=1e-6)
    shape = (40, 7)
    steps = levy_flight(np.random.default_rng(3), shape, beta=1.5, scale=0.01)
    u, v = np.random.default_rng(3).standard_normal((2, *shape))
    assert np.allclose(steps, 0.01 * levy_sigma(1.5) * u / np.abs(v) ** (1 / 1.5))
    general = levy_flight(np.random.default_rng(3), shape, beta=1.2, scale=0.02)
    assert np.allclose(general, 0.02 * levy_sigma(1.2) * u / np.abs(v) ** (1 / 1.2))


class ForcedEnergy(HHO):
    """HHO whose escape energy is set per hawk by the test (the ``energy`` hook of HHO)."""

    forced = np.zeros(1)

    def energy(self, e0, t, T):
        return self.forced.reshape(e0.shape)


def reference_moves(x, fx, prey, lower, upper, r, energy, rng, cost):
    """One HHO iteration hawk by hawk, straight from Eq. 13, 15, 18, 19 and 22.

    ``r`` holds the same per-hawk draws (E0, q, r1 .. r4, escape, r5, pick) as the optimizer
    takes; ``rng`` continues after them, for the dives' S and Levy steps. Returns the rows of
    the first objective call, per hawk the branch taken, the divers that try Z and their Z.
    """
    n, d = x.shape
    mean = x.mean(axis=0)
    rows, branch, dives = np.empty_like(x), [], []
    for i in range(n):
        e = energy[i]
        q, r1, r2, r3, r4, escape, r5, pick = r[1:, i]
        jump = 2 * (1 - r5)
        if abs(e) >= 1:
            if q >= 0.5:
                x_rand = x[min(int(pick * n), n - 1)]
                row, name = x_rand - r1 * np.abs(x_rand - 2 * r2 * x[i]), "explore-rand"
            else:
                row = (prey - mean) - r3 * (lower + r4 * (upper - lower))
                name = "explore-family"
        elif escape >= 0.5 and abs(e) >= 0.5:
            row, name = (prey - x[i]) - e * np.abs(jump * prey - x[i]), "soft"
        elif escape >= 0.5:
            row, name = prey - e * np.abs(prey - x[i]), "hard"
        elif abs(e) >= 0.5:
            row, name = prey - e * np.abs(jump * prey - x[i]), "soft-dive"
            dives.append(i)
        else:
            row, name = prey - e * np.abs(jump * prey - mean), "hard-dive"
            dives.append(i)
        rows[i] = np.clip(row, lower, upper)
        branch.append(name)
    # Z only for the divers whose Y does not beat their current cost (sequential dives).
    failed = [i for i in dives if not cost(rows[i]) < fx[i]]
    s = rng.random((len(failed), d))
    z = np.clip(rows[failed] + s * levy_flight(rng, (len(failed), d)), lower, upper)
    return rows, branch, failed, z


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorized_step_takes_the_branch_of_each_hawks_energy(seed):
    # Energies on both sides of every threshold |E| = 1 and |E| = 0.5, both signs.
    forced = np.array([1.0, -1.0, 1.7, 0.999, -0.999, 0.5, -0.5, 0.7, 0.499, -0.499, 0.2, 0.0])
    n, d = forced.size, 4
    lower, upper = np.array([-3.0, -1.0, 0.0, 2.0]), np.array([3.0, 2.0, 5.0, 9.0])
    x = np.random.default_rng(100 + seed).uniform(lower, upper, (n, d))
    centre = np.array([1.0, 0.5, 4.0, 3.0])
    batches = []

    def objective(rows):
        batches.append(rows.copy())
        return ((rows - centre) ** 2).sum(axis=1)

    ForcedEnergy.forced = forced
    opt = ForcedEnergy()
    opt.minimize(
        objective, lower, upper, population=n, termination=Termination(max_iterations=1),
        rng=np.random.default_rng(seed), initial=x,
    )  # fmt: skip

    fx = objective(x)
    batches.pop()  # the reference evaluation just above
    prey = x[int(fx.argmin())]
    rng = np.random.default_rng(seed)
    r = rng.random((9, n, 1))[..., 0]
    cost = lambda row: float(((row - centre) ** 2).sum())  # noqa: E731
    rows, branch, failed, z = reference_moves(x, fx, prey, lower, upper, r, forced, rng, cost)
    assert np.array_equal(batches[0], x)  # the initial population
    assert np.allclose(batches[1], rows, rtol=0, atol=1e-12)
    assert {b for e, b in zip(forced, branch, strict=True) if abs(e) >= 1} <= {
        "explore-rand",
        "explore-family",
    }
    assert all(
        b.startswith(("soft", "hard")) for e, b in zip(forced, branch, strict=True) if abs(e) < 1
    )
    assert all(
        b.startswith("soft") for e, b in zip(forced, branch, strict=True) if 0.5 <= abs(e) < 1
    )
    assert all(b.startswith("hard") for e, b in zip(forced, branch, strict=True) if abs(e) < 0.5)
    # Second call: Z exactly for the divers whose Y did not beat their current cost.
    if failed:
        assert len(batches) == 3
        assert np.allclose(batches[2], z, rtol=0, atol=1e-12)
    else:
        assert len(batches) == 2


def test_high_energy_only_explores_and_never_dives():
    ForcedEnergy.forced = np.full(16, 1.0)
    calls = []
    res = ForcedEnergy().minimize(
        lambda x: calls.append(x.shape[0]) or (x * x).sum(axis=1),
        -np.ones(3), np.ones(3), population=16,
        termination=Termination(max_iterations=20), rng=np.random.default_rng(0),
    )  # fmt: skip
    assert calls == [16] * 21  # one call of P rows per iteration: no dive evaluations
    assert res.evaluations == 16 * 21


def test_zero_energy_puts_every_hawk_on_the_prey():
    # |E| = 0 < 0.5: hard siege (Eq. 18) and hard dive Y (Eq. 22) both give X_prey exactly.
    ForcedEnergy.forced = np.zeros(12)
    batches = []

    def objective(x):
        batches.append(x.copy())
        return ((x - 0.3) ** 2).sum(axis=1)

    ForcedEnergy().minimize(
        objective, -np.ones(5), np.ones(5), population=12,
        termination=Termination(max_iterations=1), rng=np.random.default_rng(4),
    )  # fmt: skip
    prey = batches[0][objective(batches[0]).argmin()]
    assert np.array_equal(batches[1], np.tile(prey, (12, 1)))


def test_low_energy_dives_cost_extra_evaluations_and_stacking_uses_one_call():
    def count(dives):
        calls = []
        res = HHOPD(dives=dives).minimize(
            lambda x: calls.append(x.shape[0]) or ((x - 0.2) ** 2).sum(axis=1),
            -np.ones(6), np.ones(6), population=20,
            termination=Termination(max_iterations=100), rng=np.random.default_rng(9),
        )  # fmt: skip
        return calls, res

    seq_calls, seq = count("sequential")
    stacked_calls, stacked = count("stacked")
    assert sum(seq_calls) == seq.evaluations > 20 * 101
    assert len(stacked_calls) == 101  # one call per iteration
    assert all(20 <= c <= 40 for c in stacked_calls)
    assert all(c <= 20 for c in seq_calls)  # the P moves, then the Z of the failed divers
    assert seq_calls.count(20) >= 101
    assert seq.evaluations < stacked.evaluations


def test_greedy_variant_never_lets_a_hawk_get_worse():
    opt = HHOPD(greedy=True)
    run = Run(
        lambda x: ((x - 0.4) ** 2).sum(axis=1), -np.ones(8), np.ones(8), np.random.default_rng(2)
    )
    x = run.lower + run.rng.random((15, 8)) * run.span
    state = opt._start(run, x, run.evaluate(x))
    run.T = 50
    for t in range(50):
        run.t = t
        before = state.costs.copy()
        opt._step(state, run)
        assert np.all(state.costs <= before)
        assert np.allclose(state.costs, ((state.positions - 0.4) ** 2).sum(axis=1))


def test_hho_hyper_parameters_validate():
    with pytest.raises(ValueError, match="levy_beta"):
        HHO(levy_beta=2.5)
    with pytest.raises(ValueError, match="levy_scale"):
        HHO(levy_scale=0.0)
    with pytest.raises(ValueError, match="dives"):
        HHO(dives="parallel")
    with pytest.raises(ValueError, match="greedy"):
        HHO(greedy=1)
    with pytest.raises(ValueError, match="unknown hyper-parameter"):
        HHO(k=6)  # k belongs to HHO-PD only
