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


register_agent("constant-speed", _constant_speed)
register_agent("idm", _idm)
