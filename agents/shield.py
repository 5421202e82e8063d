"""A safety shield for the MPC agents: every applied action starts a plan verified safe.

The MPC (any predictor) proposes a plan over its horizon ``H``.  The shield extends it to a longer
window of ``W`` steps and checks it, with the scenario's own equations, against each driver
hypothesis: the HDV of every hypothesis is rolled out against the CAV's candidate trajectory, as
the env would step it.  A candidate is *verified* when, for every hypothesis, the conflict
distance stays at least ``r_safe + margin`` over the window and the window ends in the terminal
set: the CAV past ``z_c + r_safe``, or the HDV past it, or the CAV able to brake to a stop short
of ``z_c - r_safe`` (:func:`~merge_env.dynamics.stopping_distance`, exact for the env's steps)
while the HDV is moving or stands ``LIVE_GAP`` short of the band (a CAV waiting behind an HDV
stopped inside the band would wait for ever).  Positions never decrease, so the first two hold
for good, and a CAV braking from the third stays at least ``r_safe`` from the conflict point.

Candidates, in order of preference: the MPC's plan with its last action held, the MPC's plan then
hard braking, the plan chosen at the previous step shifted by one with hard braking appended,
full acceleration, hard braking.  The first verified one is applied.  If none is, the shifted
plan is applied when it is *safe*: the distance at least ``r_safe`` over the window, and the
window ending in the terminal set without the liveness condition.  If even that fails, the
candidate whose worst conflict distance is largest (``last_info`` says which happened). After
:meth:`SafetyShield.filter` a caller may offer an action of its own, checked as the plan of that
action then hard braking and taken where verified (:meth:`SafetyShield.prefer`).

What it guarantees, by induction: if the HDV drives as one of the hypotheses and the hypotheses do
not change, then once a plan is verified or safe, the shifted plan is safe at the next step (its
first ``W - 1`` steps were checked, and braking from the terminal set keeps both the distance and
the set), so every applied action keeps the conflict distance at least ``r_safe`` for good.  The
oracle's hypothesis is the true driver, so for it the guarantee holds from the first verified
step on.  The other agents' hypotheses are particles of the posterior over the driver's style
given its actions so far (:class:`~agents.bayes.DriverPosterior`): they represent the driver only
approximately early in an episode and are resampled each step, which the margin absorbs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from agents.batched_solver import PARALLEL_CALLS
from agents.bayes import PosteriorConfig
from agents.env_view import EnvView
from agents.predictors import BayesPredictor
from merge_env.dynamics import stopping_distance
from merge_env.env import checked_compiled
from merge_env.scenario import Scenario

LIVE_SPEED = 1.0  # m/s: an HDV in the band moving at least this fast is taken to be leaving it
LIVE_GAP = 2.0  # m: an HDV standing this far short of the band leaves room to cross in front of it
SHIFTED = 2  # the index of the previous plan, shifted, among the candidates


@dataclass(frozen=True)
class ShieldConfig:
    """The shield's settings.

    Attributes:
        window: steps each candidate plan is verified over (``W``; 30 steps = 6 s at 0.2 s).
        margin: distance kept above ``r_safe`` in the window, m.
        posterior: how the non-oracle agents' hypotheses, particles of the posterior over the
            driver's style, are sampled: fewer and coarser than the Bayes predictor's, since they
            are checked against every candidate at every step.
        compiled: check the candidates with the numba kernel of :mod:`agents.shield_kernel`; the
            numpy method (``False``) is its reference, and both give the same answers bit for bit.
    """

    window: int = 30
    margin: float = 0.5  # 0.1 m left seed 4497 unsafe for the AIS agents, whose hypotheses drift (docs/mpc.md)
    posterior: PosteriorConfig = field(default_factory=lambda: PosteriorConfig(particles=16, moves=1))
    compiled: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.window, int) and self.window >= 1):
            raise ValueError(f"shield window must be an integer >= 1 step, got {self.window!r}")
        if not (np.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"shield margin must be a finite number >= 0 m, got {self.margin!r}")
        checked_compiled(self.compiled)


class Hypotheses(Protocol):
    """The HDV drivers the shield verifies against, and the state they start from."""

    def reset(self, observations: np.ndarray, mask: np.ndarray) -> None: ...

    def update(self, observations: np.ndarray) -> None: ...

    def states(self, observations: np.ndarray) -> np.ndarray:
        """The state of each episode (n, 6), float64."""
        ...

    def drivers(self) -> np.ndarray:
        """``(w1, w2, w3, v_ref)`` of each episode's hypotheses, (4, n, K)."""
        ...


class TrueDriver:
    """The env's own driver and exact state (privileged: the oracle's hypotheses)."""

    def __init__(self, env: Any):
        self._view = EnvView(env)
        self._view.require_irl_driver("the oracle's shield")

    def reset(self, observations: np.ndarray, mask: np.ndarray) -> None:
        pass

    def update(self, observations: np.ndarray) -> None:
        pass

    def states(self, observations: np.ndarray) -> np.ndarray:
        return self._view.states()

    def drivers(self) -> np.ndarray:
        return self._view.drivers()[:, :, None]


class PosteriorDrivers:
    """Particles of the posterior over the driver's style given its actions so far, sampled as
    ``config`` says (the same sampler as the Bayes predictor, seeded apart from it)."""

    def __init__(self, scenario: Scenario, config: PosteriorConfig):
        self.config = config
        self._bayes = BayesPredictor(scenario, config, seed=1)
        self._past = scenario.config.conflict_point + scenario.config.r_safe

    def reset(self, observations: np.ndarray, mask: np.ndarray) -> None:
        self._bayes.reset(observations, mask)

    def update(self, observations: np.ndarray) -> None:
        # Once a vehicle is r_safe past the conflict point the shield checks nothing more, and each
        # episode's particles draw from its own generator: its later actions need not be weighed.
        obs = np.asarray(observations, float)
        self._bayes.update(obs, active=np.max(obs[:, [0, 3]], axis=1) < self._past)

    def states(self, observations: np.ndarray) -> np.ndarray:
        return np.asarray(observations, float)

    def drivers(self) -> np.ndarray:
        return np.stack(self._bayes.posterior.drivers())

    @property
    def mismatch(self) -> np.ndarray:
        """(n,): whether each episode's driver has failed the posterior's mismatch test."""
        return self._bayes.posterior.mismatch


class SafetyShield:
    """Replaces an MPC action that starts no verified plan (see the module's docstring).

    Args:
        scenario: the scenario's equations.
        hypotheses: the drivers verified against.
        config: the window, the margin and the posterior's sampling.
    """

    def __init__(self, scenario: Scenario, hypotheses: Hypotheses, config: ShieldConfig | None = None):
        self.scenario, self.hypotheses = scenario, hypotheses
        self.config = config or ShieldConfig()
        c = scenario.config
        self._brake, self._full = float(c.cav_accel[0]), float(c.cav_accel[1])
        self._plan = np.zeros((0, self.config.window))  # each episode's last chosen plan
        self._kernel = None  # agents.shield_kernel and its parameters, on the first compiled check
        self.overrides = 0
        self.last_info: dict = {}

    def observe(self, observations: np.ndarray, episode_start: np.ndarray) -> None:
        """Take each episode's new observation (n, 6), starting those in ``episode_start`` (n,);
        call before :meth:`filter` at each step."""
        mask = np.asarray(episode_start, bool)
        n = len(observations)
        if len(self._plan) != n:
            self._plan = np.full((n, self.config.window), self._brake)
            mask = np.ones(n, bool)
        self._plan[mask] = self._brake
        self.hypotheses.reset(observations, mask)
        self.hypotheses.update(observations)

    def filter(self, observations: np.ndarray, plans: np.ndarray) -> np.ndarray:
        """The action to apply in each episode (n,), m/s^2, given the MPC's ``plans`` (n, H)."""
        c = self.scenario.config
        n = len(plans)
        candidates = self.candidates(plans)
        states = self.hypotheses.states(observations)
        todo = np.flatnonzero(self._undecided(states))
        worst = np.full((n, candidates.shape[1]), np.inf)
        verified = np.ones((n, candidates.shape[1]), bool)
        worst[todo], verified[todo] = -np.inf, False
        fallback = np.zeros(n, bool)  # the shifted plan, safe though neither live nor with margin
        drivers = self.hypotheses.drivers()
        # In order of preference, each candidate only where none before it was verified.
        for j in range(candidates.shape[1]):
            if not len(todo):
                break
            w, live, safe = self.check(states[todo], drivers[:, todo], candidates[todo, j : j + 1])
            worst[todo, j], verified[todo, j] = w[:, 0], self._verified(w[:, 0], live[:, 0])
            if j == SHIFTED:
                fallback[todo] = safe[:, 0] & (w[:, 0] >= c.r_safe)
            todo = todo[~verified[todo, j]]
        fallback &= ~verified.any(axis=1)
        # argmax takes the first verified candidate in preference order, else the largest worst case
        choice = np.where(verified.any(axis=1), np.argmax(verified, axis=1), np.argmax(worst, axis=1))
        choice[fallback] = SHIFTED
        self._plan = candidates[np.arange(n), choice]
        override = self._plan[:, 0] != plans[:, 0]
        self.overrides += int(override.sum())
        self.last_info = {
            "shield_verified": verified.any(axis=1) | fallback,
            "shield_fallback": fallback,
            "shield_override": override,
            "shield_worst_distance": worst[np.arange(n), choice],
            "shield_preferred": np.zeros(n, bool),
        }
        return self._plan[:, 0].copy()

    def prefer(self, observations: np.ndarray, actions: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Take ``actions`` (m,), m/s^2, in the episodes ``rows`` (m,) instead of those
        :meth:`filter` chose at this step, where the plan of that action then hard braking is
        verified as :meth:`filter` verifies a candidate; returns which were taken (m,). The plan
        kept for the next step is then that one, so the guarantee holds as for the shield's own
        candidates. Call after :meth:`filter`, at the same step."""
        plans = np.full((len(rows), 1, self.config.window), self._brake)
        plans[:, 0, 0] = actions
        states = self.hypotheses.states(observations)[rows]
        todo = self._undecided(states)
        taken, worst = np.ones(len(rows), bool), np.full(len(rows), np.inf)
        if todo.any():
            w, live, _ = self.check(states[todo], self.hypotheses.drivers()[:, rows[todo]], plans[todo])
            worst[todo], taken[todo] = w[:, 0], self._verified(w[:, 0], live[:, 0])
        mine = rows[taken]
        self._plan[mine] = plans[taken, 0]
        info = self.last_info  # updated in place: the MPC agent's last_info holds the same arrays
        info["shield_verified"][mine], info["shield_fallback"][mine], info["shield_override"][mine] = True, False, True
        info["shield_worst_distance"][mine], info["shield_preferred"][mine] = worst[taken], True
        return taken

    def _verified(self, worst: np.ndarray, live: np.ndarray) -> np.ndarray:
        """Whether a checked plan is verified: live, and ``margin`` over ``r_safe`` at worst."""
        return live & (worst >= self.scenario.config.r_safe + self.config.margin)

    def _undecided(self, states: np.ndarray) -> np.ndarray:
        """Which episodes (n,) of ``states`` (n, 6) are still to check: once either vehicle is
        ``r_safe`` past the conflict point it stays so, and no plan can be unsafe."""
        c = self.scenario.config
        return np.max(states[:, [0, 3]], axis=1) < c.conflict_point + c.r_safe

    def candidates(self, plans: np.ndarray) -> np.ndarray:
        """The candidate plans (n, 5, W), in order of preference (see the module's docstring)."""
        n, h = plans.shape
        w = self.config.window
        if h > w:
            raise ValueError(f"the shield's window ({w} steps) is shorter than the MPC's horizon ({h})")
        tail = w - h
        held = np.concatenate([plans, np.repeat(plans[:, -1:], tail, axis=1)], axis=1)
        braked = np.concatenate([plans, np.full((n, tail), self._brake)], axis=1)
        shifted = np.concatenate([self._plan[:, 1:], np.full((n, 1), self._brake)], axis=1)
        return np.stack([held, braked, shifted, np.full((n, w), self._full), np.full((n, w), self._brake)], axis=1)

    def check(
        self, states: np.ndarray, drivers: np.ndarray, candidates: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per episode and candidate, each (n, C): the smallest conflict distance over the window
        and the hypotheses (m); whether the window ends in the terminal set for every hypothesis;
        and whether it ends in its safety part, liveness not asked."""
        if self.config.compiled:
            return self._compiled_check(states, drivers, candidates)
        c = self.scenario.config
        n, n_cand, w = candidates.shape
        k = drivers.shape[2]
        # CAV trajectory per candidate: positions at the start of each step, then after the last
        plan = np.concatenate([candidates, np.zeros((n, n_cand, 1))], axis=2)
        cav_z, cav_v = self.scenario.cav_rollout(states[:, 0, None], states[:, 1, None], plan)
        # every candidate against every hypothesis: (n, C, K, ...)
        z2 = np.broadcast_to(states[:, 3, None, None], (n, n_cand, k))
        v2 = np.broadcast_to(states[:, 4, None, None], (n, n_cand, k))
        d = tuple(np.broadcast_to(x[:, None, :], (n, n_cand, k)) for x in drivers)
        hdv_z, hdv_v = self.scenario.hdv_rollout(
            z2, v2, cav_z[:, :, None, :w], cav_v[:, :, None, :w], d
        )  # after steps 1..W
        z1 = cav_z[:, :, None, 1:]
        distance = np.sqrt((z1 - c.conflict_point) ** 2 + (hdv_z - c.conflict_point) ** 2).min(axis=-1)
        z1_end, v1_end = cav_z[:, :, -1], cav_v[:, :, -1]
        stoppable = z1_end + self._stopping(v1_end) <= c.conflict_point - c.r_safe
        past = (z1_end >= c.conflict_point + c.r_safe)[:, :, None] | (hdv_z[..., -1] >= c.conflict_point + c.r_safe)
        # A CAV waiting short of the band is safe, but waits for ever if the HDV stops inside it.
        hdv_clear = (hdv_z[..., -1] <= c.conflict_point - c.r_safe - LIVE_GAP) | (hdv_v[..., -1] >= LIVE_SPEED)
        live = past | (stoppable[:, :, None] & hdv_clear)
        safe = past | stoppable[:, :, None]
        return distance.min(axis=2), live.all(axis=2), safe.all(axis=2)

    def _compiled_check(self, states, drivers, candidates):
        """:meth:`check` by :func:`agents.shield_kernel.check`."""
        if self._kernel is None:
            from agents import shield_kernel  # imports numba: only for a compiled shield
            from merge_env.step_kernel import packed

            c = self.scenario.config
            numbers = shield_kernel.constants(c.r_safe, self._brake, c.cav_speed[0] <= 0, LIVE_GAP, LIVE_SPEED)
            self._kernel = shield_kernel.check, packed(self.scenario.params, self.scenario.hdv), numbers
        kernel, q, numbers = self._kernel
        # C-contiguous float64 only: another layout would compile (and cache) another signature.
        states, drivers, candidates = (np.ascontiguousarray(a, float) for a in (states, drivers, candidates))
        shape = candidates.shape[:2]
        worst, live, safe = np.empty(shape), np.empty(shape, bool), np.empty(shape, bool)
        with PARALLEL_CALLS:
            kernel(states, drivers, candidates, q, numbers, worst, live, safe)
        return worst, live, safe

    def _stopping(self, v: np.ndarray) -> np.ndarray:
        c = self.scenario.config
        if c.cav_speed[0] > 0:  # a CAV that may not stand never stops short of anything
            return np.full(np.shape(v), np.inf)
        return stopping_distance(v, self._brake, c.dt)
