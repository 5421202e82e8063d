"""Predictors of the HDV's future ``(z2_hat, v2_hat)`` at steps ``1..H``, as MPC plug-ins.

A predictor serves a batch of ``n`` episodes at once (``n = 1`` for a single env):

- ``reset(observations, mask)`` where episodes start (``mask`` (n,) bools);
- ``update(observations)`` with each new observation ``y_t`` (n, 6);
- ``predict(observations, plans)`` given the CAV's planned accelerations (n, H), returning the
  predicted HDV positions and speeds, each (n, H).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from agents.bayes import DriverPosterior, PosteriorConfig
from agents.env_view import EnvView
from agents.mpc_problem import MPCConfig
from merge_env.config import MergeRampConfig
from merge_env.scenario import Scenario


class Predictor(Protocol):
    """What the iterative MPC needs from a model of the HDV."""

    def reset(self, observations: np.ndarray, mask: np.ndarray) -> None: ...

    def update(self, observations: np.ndarray) -> None: ...

    def predict(self, observations: np.ndarray, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class ConstantVelocityPredictor:
    """The HDV keeps its current speed: ``z2_hat_k = z2 + k dt v2``."""

    def __init__(self, horizon: int, dt: float):
        self._k_dt = dt * np.arange(1, horizon + 1)

    def reset(self, observations: np.ndarray, mask: np.ndarray) -> None:
        pass

    def update(self, observations: np.ndarray) -> None:
        pass

    def reorder(self, rows: np.ndarray) -> None:
        pass  # no memory

    def predict(self, observations: np.ndarray, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z2, v2 = observations[:, 3:4], observations[:, 4:5]
        return z2 + self._k_dt * v2, np.repeat(v2, len(self._k_dt), axis=1)


class OraclePredictor:
    """The env's own HDV drivers rolled out against the plans: privileged, an upper bound.

    It steps the scenario from the env's exact float64 state with each episode's true driver, so
    its prediction is what the env will do if the CAV follows the plan.

    Args:
        env: the env whose episodes are being controlled: any env :class:`~agents.env_view.EnvView`
            reads (a single or vector MergeRamp-v0 env, or a gymnasium or SB3 vector env of them).
    """

    def __init__(self, env: Any):
        if env is None:
            raise ValueError("the oracle predictor reads the env's true state: pass env=")
        self._view = EnvView(env)
        self._view.require_irl_driver("the oracle predictor")
        self._scenario = Scenario(self._view.config)

    def reset(self, observations: np.ndarray, mask: np.ndarray) -> None:
        pass

    def update(self, observations: np.ndarray) -> None:
        pass

    def predict(self, observations: np.ndarray, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        state = self._view.states()
        if len(state) != len(plans):
            raise ValueError(f"the oracle's env runs {len(state)} episodes but {len(plans)} plans were given")
        return rollout_hdv(self._scenario, state, self._view.drivers(), plans)


class BayesPredictor:
    """The Bayes-optimal prediction: the mean, over the posterior of the HDV driver's style given
    its actions so far (:class:`~agents.bayes.DriverPosterior`), of the HDV rolled out against the
    plans.  It knows the driver model class and the prior over styles, not the driver.

    Each episode's particles are seeded from its first observation, so an episode gets the same
    prediction whichever batch it runs in. Where the posterior's mismatch test finds the driver
    outside the model class (:attr:`~agents.bayes.DriverPosterior.mismatch`), the prediction is
    constant velocity's.

    Args:
        scenario: the scenario the HDV lives in.
        config: the posterior's sampling settings.
        seed: mixed into every episode's seed.
    """

    reports_variance = True  # ``variance`` holds the last prediction's posterior variance

    def __init__(self, scenario: Scenario, config: PosteriorConfig | None = None, seed: int = 0):
        self.scenario, self.config, self.seed = scenario, config or PosteriorConfig(particles=64), seed
        self.posterior: DriverPosterior | None = None
        self._last: np.ndarray | None = None
        self.variance: np.ndarray | None = None  # of the last prediction's positions (n, H), m^2

    def reset(self, observations: np.ndarray, mask: np.ndarray) -> None:
        n = len(observations)
        if self.posterior is None or self.posterior.n != n:
            c = self.scenario.config
            self.posterior = DriverPosterior(self.scenario.hdv, c.driver_distribution, n, self.config)
            self._last, mask = np.array(observations, float), np.ones(n, bool)
        keys = [
            (self.seed, *np.frombuffer(o.astype(np.float32).tobytes(), np.uint32).tolist())
            for o in np.asarray(observations)[mask]
        ]
        self.posterior.reset(mask, keys)
        self._fresh = np.asarray(mask, bool).copy()

    def reorder(self, rows: np.ndarray) -> None:
        """Give episode ``k`` the posterior and last observation of episode ``rows[k]`` (the
        traffic MPC's partners change rank: :class:`~agents.traffic_view.PartnerTracker`)."""
        if self.posterior is not None and self.posterior.n == len(rows):
            self.posterior.reorder(rows)
            self._last, self._fresh = self._last[rows], self._fresh[rows]

    def update(self, observations: np.ndarray, active: np.ndarray | None = None) -> None:
        """Condition on the HDV's last action in each episode, or only in those ``active`` (n,)."""
        obs = np.asarray(observations, float)
        prev = self._last
        valid = ~self._fresh if active is None else ~self._fresh & np.asarray(active, bool)
        # The HDV's action of the last step is in this observation, from the state of the last.
        self.posterior.observe(prev[:, 3], prev[:, 4], prev[:, 0], prev[:, 1], obs[:, 5], valid)
        self._last, self._fresh = obs.copy(), np.zeros(len(obs), bool)

    def predict(self, observations: np.ndarray, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, h = plans.shape
        k = self.posterior.config.particles
        states = np.repeat(np.asarray(observations, float), k, axis=0)
        drivers = np.stack([d.reshape(-1) for d in self.posterior.drivers()])
        z, v = rollout_hdv(self.scenario, states, drivers, np.repeat(plans, k, axis=0))
        z, v = z.reshape(n, k, h), v.reshape(n, k, h)
        self.variance = z.var(axis=1)  # of the positions: the prediction's own uncertainty, m^2
        z, v = z.mean(axis=1), v.mean(axis=1)
        outside = self.posterior.mismatch
        if outside.any():
            steps = self.scenario.config.dt * np.arange(1, h + 1)
            obs = np.asarray(observations, float)
            z[outside] = obs[outside, 3:4] + steps * obs[outside, 4:5]
            v[outside] = obs[outside, 4:5]
        return z, v


class IRLPredictor(BayesPredictor):
    """The HDV driven by one estimate of its style, rolled out against the plans: the posterior
    mean of ``(log10 w1, log10 w2, v_ref)`` given its actions so far (Bayesian IRL,
    :class:`~agents.bayes.DriverPosterior`).  A point estimate, so cheaper and less exact than
    :class:`BayesPredictor`, which averages the rollouts of the whole posterior.
    """

    reports_variance = False

    def predict(self, observations: np.ndarray, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        style = self.posterior.x.mean(axis=1, keepdims=True)  # (n, 1, 3)
        drivers = np.stack([d[:, 0] for d in self.posterior.drivers_of(style)])
        return rollout_hdv(self.scenario, np.asarray(observations, float), drivers, plans)


def rollout_hdv(scenario: Any, states: np.ndarray, drivers: np.ndarray, plans: np.ndarray):
    """HDV positions and speeds (n, H) when the CAV follows ``plans`` (n, H) from ``states`` (n, 6)
    and each HDV drives as ``drivers`` ``(w1, w2, w3, v_ref)`` (4, n) in ``scenario``."""
    cav_z, cav_v = scenario.cav_rollout(states[:, 0], states[:, 1], plans)
    return scenario.hdv_rollout(states[:, 3], states[:, 4], cav_z, cav_v, tuple(drivers))


class AISPredictor:
    """The learned AIS world model: ``s_t = psi(s_{t-1}, y_t)`` each step, then the decoder's HDV
    positions for the plan; speeds are the positions' central differences. Runs the model's
    compiled forward pass (:class:`~agents.ais_inference.AISInference`), not torch's.

    Args:
        model: a trained :class:`~agents.ais_model.AISModel`.
    """

    def __init__(self, model: Any):
        from agents.ais_inference import AISInference  # imports torch: only for an AIS agent

        self.model = model.eval()
        self.inference = AISInference(self.model)
        self.state: np.ndarray | None = None  # (n, state_dim) float32

    def reset(self, observations: np.ndarray, mask: np.ndarray) -> None:
        if self.state is None or len(self.state) != len(observations):
            self.state = self.inference.initial_state(len(observations))
        self.state[np.asarray(mask, bool)] = 0.0

    def update(self, observations: np.ndarray) -> None:
        self.state = self.inference.encode(self.state, observations)

    def reorder(self, rows: np.ndarray) -> None:
        """Give episode ``k`` the memory of episode ``rows[k]`` (the traffic MPC's partners change
        rank from step to step: :class:`~agents.traffic_view.PartnerTracker`)."""
        if self.state is not None and len(self.state) == len(rows):
            self.state = self.state[rows]

    def predict(self, observations: np.ndarray, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.model.config
        action = plans if cfg.condition_on_plan else plans[:, :1]
        return self.inference.trajectory(self.state, observations, action)


PREDICTORS = ("cv", "oracle", "irl", "ais", "bayes")


def make_predictor(kind: str, env: Any, scenario: MergeRampConfig, mpc: MPCConfig, ais: Any = None) -> Predictor:
    """The HDV predictor ``kind`` for an MPC agent of ``mpc`` in ``scenario``.

    Args:
        kind: ``cv``, ``oracle`` (reads ``env``), ``irl``, ``bayes`` or ``ais`` (with the model ``ais``).
        env: the env the agent controls (only the oracle reads it).
    """
    if kind == "oracle":
        return OraclePredictor(env)
    if kind == "irl":
        return IRLPredictor(Scenario(scenario))
    if kind == "bayes":
        return BayesPredictor(Scenario(scenario))
    if kind == "ais":
        if ais.config.horizon != mpc.horizon:
            raise ValueError(
                f"the AIS model predicts {ais.config.horizon} steps; the MPC horizon must match, "
                f"got horizon={mpc.horizon}"
            )
        return AISPredictor(ais)
    if kind == "cv":
        return ConstantVelocityPredictor(mpc.horizon, mpc.dt)
    raise ValueError(f"unknown predictor {kind!r}; choose one of {list(PREDICTORS)}")
