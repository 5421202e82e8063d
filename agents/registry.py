"""Agents by name: ``load_agent("idm")``, and what each one takes (:class:`AgentSpec`).

The command line, the benchmark and the closed-loop tool read the specs instead of keeping lists
of their own: which agents are MPC agents (they take ``rho``), which take an AIS ``model``, which
look into the env (privileged), and which are rows of the default benchmark.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from agents.base import Agent
from agents.baselines import ConstantSpeedAgent, IDMAgent, IDMParams
from agents.env_view import config_of, traffic_config_of
from agents.impc import IterativeMPCAgent
from agents.irl_driver import IRLDriverAgent
from agents.mpc_problem import MPCConfig
from agents.predictors import make_predictor
from agents.right_of_way import GuardConfig, GuardedAgent, RightOfWayGuard
from agents.robust import RobustAgent
from agents.sb3_policy import load_sb3_agent
from agents.shield import PosteriorDrivers, SafetyShield, ShieldConfig, TrueDriver
from agents.shipped import load_ais, sb3_policy_dir
from agents.solvers import make_solver
from agents.traffic_mpc import TrafficMPCAgent
from agents.yielding import YieldConfig, YieldingIDMAgent
from merge_env.scenario import Scenario
from merge_env.traffic.env import observation_space as traffic_observation_space

ROBUST_MODEL = "families"  # the AIS model trained on IRL, IDM and SUMO drivers together
ROBUST_MISMATCH_STEPS = 3  # informative steps in a row outside the posterior (docs/mpc.md)


@dataclass(frozen=True)
class AgentSpec:
    """A registered agent and the options it takes.

    Attributes:
        name: the name ``load_agent`` takes.
        factory: ``factory(env=None, config=None, **options) -> Agent``.
        description: one line for listings.
        takes_rho: an MPC agent: it takes ``rho`` (s), ``horizon`` (steps), ``solver``, ``j_max``
            and ``shield`` (True or a :class:`~agents.shield.ShieldConfig`: the safety shield).
        takes_model: it takes ``model=`` (a shipped AIS model name or a checkpoint path).
        takes_path: it takes ``path=`` (a trained policy directory).
        privileged: it reads the env's true state and driver, so it needs ``env=``.
        in_benchmark: a row of ``merge-ramp benchmark`` by default.
        default_model: the shipped AIS model it loads without ``model=``.
        traffic: it acts on MergeRampTraffic-v0's own observation, not MergeRamp-v0's
            (:func:`agents.traffic.load_traffic_agent` loads it as it is).
    """

    name: str
    factory: Callable[..., Agent]
    description: str
    takes_rho: bool = False
    takes_model: bool = False
    takes_path: bool = False
    privileged: bool = False
    in_benchmark: bool = True
    default_model: str | None = None
    traffic: bool = False


_REGISTRY: dict[str, AgentSpec] = {}


def register_agent(name: str, factory: Callable[..., Agent], description: str = "", **options: Any) -> AgentSpec:
    """Make ``factory(**kwargs)`` available as ``load_agent(name, **kwargs)``; ``options`` are the
    :class:`AgentSpec` flags."""
    if name in _REGISTRY:
        raise ValueError(f"agent {name!r} is already registered")
    spec = AgentSpec(name, factory, description, **options)
    _REGISTRY[name] = spec
    return spec


def unregister_agent(name: str) -> None:
    """Remove ``name`` from the registry (an agent registered for an experiment or a test)."""
    agent_spec(name)
    del _REGISTRY[name]


def available_agents(include_traffic: bool = False) -> list[str]:
    """Names accepted by :func:`load_agent` for MergeRamp-v0, sorted; with ``include_traffic``
    also those of MergeRampTraffic-v0's own observation (:attr:`AgentSpec.traffic`)."""
    return sorted(name for name, spec in _REGISTRY.items() if include_traffic or not spec.traffic)


def agent_spec(name: str) -> AgentSpec:
    """The spec of the agent registered as ``name``."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown agent {name!r}; available: {available_agents(include_traffic=True)}") from None


def benchmark_agents() -> list[str]:
    """The default rows of the benchmark, in registration order."""
    return [name for name, spec in _REGISTRY.items() if spec.in_benchmark]


def load_agent(name: str, guard: bool | GuardConfig = False, **kwargs: Any) -> Agent:
    """The agent registered as ``name``.

    Every agent accepts ``env=`` (the env it will control, whose config it plans with) or
    ``config=``, and ``guard`` (True or a :class:`~agents.right_of_way.GuardConfig`: the
    right-of-way guard on its actions, :mod:`agents.right_of_way`); the rest of ``kwargs`` go to
    the agent's own constructor.
    """
    spec = agent_spec(name)
    if spec.traffic and guard not in (False, None):
        raise ValueError(
            f"the guard reads MergeRamp-v0's pair observation; {name} reads the traffic's "
            "(a traffic agent's guard is in its name, as mpc-cv-traffic-guarded)"
        )
    if spec.privileged and kwargs.get("env") is None:
        raise ValueError(f"{name} needs the env whose true state it reads: load_agent({name!r}, env=env)")
    agent = spec.factory(**kwargs)
    if guard is False or guard is None:
        return agent
    if not (guard is True or isinstance(guard, GuardConfig)):
        raise ValueError(f"guard must be True, False or a GuardConfig, got {guard!r}")
    return GuardedAgent(agent, RightOfWayGuard(agent.config, None if guard is True else guard))


def _constant_speed(env=None, config=None) -> Agent:
    return ConstantSpeedAgent(config_of(env, config))


def _idm(env=None, config=None, **params) -> Agent:
    return IDMAgent(config_of(env, config), IDMParams(**params))


def _idm_yielding(env=None, config=None, yield_gap: float = 30.0, patience: float = 2.0) -> Agent:
    agent = YieldingIDMAgent(config_of(env, config), yielding=YieldConfig(yield_gap, patience))
    return GuardedAgent(agent, RightOfWayGuard(agent.config))


def _irl_driver(env=None, config=None, seed: int | None = None) -> Agent:
    return IRLDriverAgent(config_of(env, config), seed=seed)


def _mpc(predictor: str, default_j_max: int, default_model: str | None = None, default_shield: bool = False):
    def factory(
        env=None,
        config=None,
        rho: float = 1.0,
        solver: str = "auto",
        j_max: int = default_j_max,
        model: str | None = default_model,
        shield: bool | ShieldConfig = default_shield,
        **mpc,
    ) -> Agent:
        if model is not None and predictor != "ais":
            raise ValueError(f"model= is for the AIS agents; the {predictor} predictor has no model")
        scenario = config_of(env, config)
        ais = load_ais(model) if predictor == "ais" else None
        if ais is not None:  # the MPC plans over the steps the model predicts
            mpc.setdefault("horizon", ais.config.horizon)
        mpc_cfg = MPCConfig.from_env(scenario, rho=rho, **mpc)
        hdv = make_predictor(predictor, env, scenario, mpc_cfg, ais)
        one = make_solver("batched" if solver == "auto" else solver, mpc_cfg)
        guard = _shield(shield, predictor, env, scenario)
        return IterativeMPCAgent(scenario, hdv, mpc_cfg, one, j_max=j_max, shield=guard)

    return factory


def _shield(option: bool | ShieldConfig, predictor: str, env, scenario) -> SafetyShield | None:
    """The safety shield an MPC agent's ``shield=`` asks for: the oracle verifies against the true
    driver, the others against particles of the posterior over the driver's style."""
    if option is False or option is None:
        return None
    if option is True:
        option = ShieldConfig()
    if not isinstance(option, ShieldConfig):
        raise ValueError(f"shield must be True, False or a ShieldConfig, got {option!r}")
    equations = Scenario(scenario)
    hypotheses = TrueDriver(env) if predictor == "oracle" else PosteriorDrivers(equations, option.posterior)
    return SafetyShield(equations, hypotheses, option)


def _robust(
    env=None,
    config=None,
    rho: float = 1.0,
    model: str = ROBUST_MODEL,
    mismatch_steps: int = ROBUST_MISMATCH_STEPS,
    pace: bool = False,
    **mpc,
) -> Agent:
    """The recommended agent (:mod:`agents.robust`); ``pace``: its fallback's pace where the
    shield verifies it, before the mismatch test fires."""
    posterior = dataclasses.replace(ShieldConfig().posterior, mismatch_steps=mismatch_steps)
    shield = ShieldConfig(posterior=posterior)
    agent = _mpc("ais", 3, model, shield)(env=env, config=config, rho=rho, **mpc)
    return RobustAgent(agent, YieldingIDMAgent(agent.config), RightOfWayGuard(agent.config), pace=pace)


def _sb3(name: str):
    def factory(env=None, config=None, path: str | None = None, trust_pickle: bool = False) -> Agent:
        directory = sb3_policy_dir(name) if path is None else path
        return load_sb3_agent(directory, config_of(env, config), trust_pickle=trust_pickle)

    return factory


def _sb3_traffic(name: str):
    def factory(env=None, config=None, path: str | None = None, trust_pickle: bool = False) -> Agent:
        traffic = traffic_config_of(name, env, config)
        size = traffic_observation_space(traffic).shape[0]
        directory = sb3_policy_dir(name) if path is None else path
        return load_sb3_agent(directory, traffic.scenario, trust_pickle=trust_pickle, obs_dim=size)

    return factory


def _mpc_traffic(predictor: str, default_j_max: int, default_model: str | None, guarded: bool):
    def factory(
        env=None,
        config=None,
        rho: float = 1.0,
        partners: int = 2,
        j_max: int = default_j_max,
        model: str | None = default_model,
        **mpc,
    ) -> Agent:
        """The MPC of MergeRampTraffic-v0's ego against its next ``partners`` ramp vehicles, each
        predicted by ``predictor`` (:mod:`agents.traffic_mpc`), with the right-of-way guard
        against each if ``guarded``."""
        traffic = traffic_config_of(f"the traffic MPC ({predictor})", env, config)
        if isinstance(partners, int) and not isinstance(partners, bool) and partners > traffic.k_nearest:
            raise ValueError(
                f"partners = {partners} is more than the {traffic.k_nearest} vehicles the observation shows"
            )
        if model is not None and predictor != "ais":
            raise ValueError(f"model= is for the AIS agents; the {predictor} predictor has no model")
        ais = load_ais(model) if predictor == "ais" else None
        if ais is not None:  # the MPC plans over the steps the model predicts
            mpc.setdefault("horizon", ais.config.horizon)
        mpc.setdefault("leader", True)  # the lane's leader in the MPC (``leader=False``: the cap alone)
        mpc_cfg = MPCConfig.from_env(traffic.scenario, rho=rho, partners=partners, **mpc)
        hdv = make_predictor(predictor, None, traffic.scenario, mpc_cfg, ais)
        guard = RightOfWayGuard(traffic.scenario) if guarded else None
        return TrafficMPCAgent(traffic, mpc_cfg, make_solver("batched", mpc_cfg), hdv, j_max, guard)

    return factory


def _register_mpc(
    name: str, predictor: str, j_max: int, description: str, model: str | None = None, **flags: Any
) -> None:
    """Register the MPC agent ``name`` and, as ``name-shielded``, the same with the safety shield."""
    for suffix, shield in (("", False), ("-shielded", True)):
        register_agent(
            name + suffix,
            _mpc(predictor, j_max, model, shield),
            description + (", with the safety shield" if shield else ""),
            takes_rho=True,
            takes_model=predictor == "ais",
            default_model=model,
            **(flags | {"in_benchmark": False} if shield else flags),
        )


# Registration order is the benchmark's row order.
_register_mpc(
    "impc-ais-safe", "ais", 3, "the paper's agent: iterative MPC with the AIS model of the safe dataset", model="safe"
)
_register_mpc(
    "impc-ais-exploratory", "ais", 3, "the same with the model of the exploratory dataset", model="exploratory"
)
_register_mpc(
    "impc-ais-mixed",
    "ais",
    3,
    "the same with the model of both strategies' data (8000 episodes each)",
    model="mixed",
    in_benchmark=False,
)
_register_mpc(
    "impc-ais-sumo",
    "ais",
    3,
    "the same with the model of exploratory data against SUMO's drivers (MergeRampSumo-v0)",
    model="sumo",
    in_benchmark=False,
)
_register_mpc("mpc-irl", "irl", 3, "iterative MPC against a point estimate of the HDV driver's style (safe strategy)")
_register_mpc(
    "mpc-bayes",
    "bayes",
    3,
    "iterative MPC with the Bayes-optimal predictor: the posterior over the driver's style (knows the class)",
)
_register_mpc("mpc-cv", "cv", 1, "MPC with a constant-velocity HDV")
_register_mpc(
    "mpc-oracle", "oracle", 3, "iterative MPC with the env's true driver (privileged, an upper bound)", privileged=True
)
register_agent("ppo", _sb3("ppo"), "stable-baselines3 PPO (shipped; path= loads another)", takes_path=True)
register_agent("sac", _sb3("sac"), "stable-baselines3 SAC (shipped; path= loads another)", takes_path=True)
register_agent(
    "ppo-traffic",
    _sb3_traffic("ppo-traffic"),
    "stable-baselines3 PPO trained on MergeRampTraffic-v0's ego, on its observation (shipped)",
    takes_path=True,
    in_benchmark=False,
    traffic=True,
)
for _name, _predictor, _j_max, _model, _what in (
    ("mpc-cv-traffic", "cv", 1, None, "MPC against its next 2 ramp vehicles at constant velocity"),
    ("impc-ais-traffic", "ais", 3, "safe", "iterative MPC against its next 2 ramp vehicles, the AIS model on each"),
    ("mpc-bayes-traffic", "bayes", 3, None, "iterative MPC against its next 2 ramp vehicles, the posterior on each"),
):
    for _suffix, _guarded in (("", False), ("-guarded", True)):
        register_agent(
            _name + _suffix,
            _mpc_traffic(_predictor, _j_max, _model, _guarded),
            f"MergeRampTraffic-v0's ego: {_what} (partners=), and its leader (leader=)"
            + (", under the right-of-way guard against each" if _guarded else ""),
            takes_rho=True,
            takes_model=_model is not None,
            default_model=_model,
            in_benchmark=False,
            traffic=True,
        )
register_agent("idm", _idm, "IDM car-following with the HDV as virtual leader")
register_agent("constant-speed", _constant_speed, "zero acceleration", in_benchmark=False)
register_agent(
    "idm-guarded",
    lambda **kw: load_agent("idm", guard=True, **kw),
    "idm with the right-of-way guard: never takes the right of way from any bounded HDV",
    in_benchmark=False,
)
register_agent(
    "idm-yielding",
    _idm_yielding,
    "the robust agent's fallback: guarded IDM that goes first or yields unmistakably",
    in_benchmark=False,
)
register_agent(
    "impc-ais-guarded",
    lambda **kw: load_agent("impc-ais-safe-shielded", guard=True, **kw),
    "impc-ais-safe-shielded with the right-of-way guard: never takes the right of way from any bounded HDV",
    takes_rho=True,
    takes_model=True,
    default_model="safe",
    in_benchmark=False,
)
register_agent(
    "impc-ais-robust",
    _robust,
    "the recommended agent: impc-ais-safe-shielded while the driver fits the IRL posterior, "
    "idm-yielding once its mismatch test says it does not",
    takes_rho=True,
    takes_model=True,
    default_model=ROBUST_MODEL,
    in_benchmark=False,
)
register_agent(
    "impc-ais-robust-paced",
    lambda **kw: load_agent("impc-ais-robust", pace=True, **kw),
    "impc-ais-robust taking its fallback's faster action, where the shield verifies it, before the mismatch test fires",
    takes_rho=True,
    takes_model=True,
    default_model=ROBUST_MODEL,
    in_benchmark=False,
)
register_agent(
    "irl-driver", _irl_driver, "the human driver model with roles swapped (the exploratory CAV)", in_benchmark=False
)
