"""Agents by name: ``load_agent("idm")``; later modules add their names with :func:`register_agent`."""

from __future__ import annotations

from typing import Any, Callable

from agents.base import Agent, config_of
from agents.baselines import ConstantSpeedAgent, IDMAgent, IDMParams

_REGISTRY: dict[str, Callable[..., Agent]] = {}


def register_agent(name: str, factory: Callable[..., Agent]) -> None:
    """Make ``factory(**kwargs)`` available as ``load_agent(name, **kwargs)``."""
    if name in _REGISTRY:
        raise ValueError(f"agent {name!r} is already registered")
    _REGISTRY[name] = factory


def available_agents() -> list[str]:
    """Names accepted by :func:`load_agent`."""
    return sorted(_REGISTRY)


def load_agent(name: str, **kwargs: Any) -> Agent:
    """The agent registered as ``name``.

    Every agent accepts ``env=`` (whose ``unwrapped.config`` it plans with) or ``config=``; the
    rest of ``kwargs`` go to the agent's own constructor.
    """
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown agent {name!r}; available: {available_agents()}") from None
    return factory(**kwargs)


def _constant_speed(env=None, config=None) -> Agent:
    return ConstantSpeedAgent(config_of(env, config))


def _idm(env=None, config=None, **params) -> Agent:
    return IDMAgent(config_of(env, config), IDMParams(**params))


def _irl_driver(env=None, config=None, seed: int | None = None) -> Agent:
    from agents.irl_driver import IRLDriverAgent

    return IRLDriverAgent(config_of(env, config), seed=seed)


def _mpc(predictor: str, default_j_max: int, default_model: str | None = None):
    def factory(env=None, config=None, rho: float = 1.0, solver: str = "auto", j_max: int = default_j_max,
                model: str | None = default_model, **mpc):
        from agents.impc import IterativeMPCAgent
        from agents.mpc_problem import MPCConfig
        from agents.solvers import make_solver

        scenario = config_of(env, config)
        ais = _ais_model(predictor, model)
        if ais is not None:  # the MPC plans over the steps the model predicts
            mpc.setdefault("horizon", ais.config.horizon)
        mpc_cfg = MPCConfig.from_env(scenario, rho=rho, **mpc)
        hdv = _predictor(predictor, env, scenario, mpc_cfg, ais)
        if solver == "auto":  # SQP for one episode, the batched solver for a batch of them
            return IterativeMPCAgent(scenario, hdv, mpc_cfg, make_solver("sqp", mpc_cfg), j_max=j_max,
                                     batch_solver=make_solver("batched", mpc_cfg))
        return IterativeMPCAgent(scenario, hdv, mpc_cfg, make_solver(solver, mpc_cfg), j_max=j_max)

    return factory


def _ais_model(kind: str, model: str | None):
    """The AIS model of an ``ais`` predictor (None for the other kinds, which take no model)."""
    if kind != "ais":
        if model is not None:
            raise ValueError(f"model= is for the AIS agents; the {kind} predictor has no model")
        return None
    from agents.shipped import load_ais

    return load_ais(model)


def _predictor(kind: str, env, scenario, mpc_cfg, ais=None):
    """The HDV predictor ``kind`` (cv, oracle, irl, ais with its model ``ais``) for an MPC agent."""
    from agents import predictors
    from merge_env.scenario import Scenario

    if kind == "oracle":
        if env is None:
            raise ValueError("mpc-oracle needs the env it looks into: load_agent('mpc-oracle', env=env)")
        return predictors.OraclePredictor(env)
    if kind == "irl":
        return predictors.IRLPredictor(Scenario(scenario))
    if kind == "ais":
        if ais.config.horizon != mpc_cfg.horizon:
            raise ValueError(f"the AIS model predicts {ais.config.horizon} steps; the MPC horizon must match, "
                             f"got horizon={mpc_cfg.horizon}")
        return predictors.AISPredictor(ais)
    return predictors.ConstantVelocityPredictor(mpc_cfg.horizon, mpc_cfg.dt)


def _sb3(name: str):
    def factory(env=None, config=None, path: str | None = None) -> Agent:
        from agents.shipped import load_sb3
        from train.sb3_training import load_sb3_agent

        scenario = config_of(env, config)
        return load_sb3_agent(path, scenario) if path else load_sb3(name, scenario)

    return factory


register_agent("constant-speed", _constant_speed)
register_agent("idm", _idm)
register_agent("mpc-cv", _mpc("cv", default_j_max=1))
register_agent("mpc-oracle", _mpc("oracle", default_j_max=3))
register_agent("mpc-irl", _mpc("irl", default_j_max=3))
register_agent("irl-driver", _irl_driver)
register_agent("ppo", _sb3("ppo"))
register_agent("sac", _sb3("sac"))
register_agent("impc-ais-safe", _mpc("ais", default_j_max=3, default_model="safe"))
register_agent("impc-ais-exploratory", _mpc("ais", default_j_max=3, default_model="exploratory"))
