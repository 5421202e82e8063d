"""agents: CAV controllers for MergeRamp-v0 behind stable-baselines3's ``predict`` protocol."""

from agents.base import Agent
from agents.baselines import ConstantSpeedAgent, IDMAgent, IDMParams
from agents.registry import (
    AgentSpec,
    agent_spec,
    available_agents,
    benchmark_agents,
    load_agent,
    register_agent,
    unregister_agent,
)

__all__ = [
    "Agent",
    "AgentSpec",
    "ConstantSpeedAgent",
    "IDMAgent",
    "IDMParams",
    "agent_spec",
    "available_agents",
    "benchmark_agents",
    "load_agent",
    "register_agent",
    "unregister_agent",
]
