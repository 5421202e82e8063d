"""agents: CAV controllers for MergeRamp-v0 behind stable-baselines3's ``predict`` protocol."""

from agents.base import Agent
from agents.baselines import ConstantSpeedAgent, IDMAgent, IDMParams
from agents.registry import available_agents, load_agent, register_agent

__all__ = ["Agent", "ConstantSpeedAgent", "IDMAgent", "IDMParams", "available_agents", "load_agent", "register_agent"]
