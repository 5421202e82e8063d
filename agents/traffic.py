"""Any registered agent driving MergeRampTraffic-v0's ego CAV.

:class:`TrafficAgent` reads, off the traffic observation, the ego's conflict partner (the ramp
vehicle next to reach the conflict point, as the traffic env defines it) and its leader (the nearest
vehicle ahead on the main road, or past the conflict point, other than the partner). The pair
agent acts on the ego and its partner as if they were MergeRamp-v0's pair, and the action is
capped by IDM car-following behind the leader, so that the pair agent's merging and the lane's
car-following both hold: the tighter of the two applies. Each new partner is a new pair to the
pair agent (its memory, such as the AIS model's state or the shield's posterior, starts afresh):
:class:`~agents.traffic_view.PartnerTracker` tells a new partner from the last step's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.base import Agent, episode_starts
from agents.baselines import IDMAgent
from agents.env_view import traffic_config_of
from agents.registry import agent_spec, load_agent
from agents.traffic_view import Neighbours, PartnerTracker, U, V, Z
from merge_env.traffic import TrafficConfig
from merge_env.traffic.sim import FEATURES

NO_PARTNER = (-200.0, 0.0, 0.0)  # (z, v, u): a ramp vehicle too far back to matter, for an empty ramp


class TrafficAgent:
    """A pair agent on the ego and its conflict partner, capped by car-following behind the leader.

    Args:
        pair: the agent that plans the merge (any :class:`~agents.base.Agent`).
        traffic: the traffic env's settings.
    """

    def __init__(self, pair: Agent, traffic: TrafficConfig):
        self.pair, self.traffic = pair, traffic
        self.follow = IDMAgent(traffic.scenario)
        self.rows = 1 + traffic.k_nearest
        self.tracker = PartnerTracker(1, traffic.scenario.dt)

    def predict(self, observation, state: Any = None, episode_start=None, deterministic: bool = True):
        """The ego's acceleration (1,) or (N, 1), m/s^2, for traffic observations (see
        :meth:`agents.base.Agent.predict`)."""
        obs = np.asarray(observation, np.float64)
        single = obs.ndim == 1
        rows = obs.reshape(-1, self.rows, len(FEATURES))
        seen = Neighbours(rows, self.traffic)
        pair_obs, leader_gap, leader_v = self.read(rows, seen)
        starts = episode_starts(episode_start, len(rows))
        _, present, was = self.tracker.update(seen, starts)
        starts = starts | (present[:, 0] & (was[:, 0] < 0))  # a partner new to the ego: a new pair
        u_pair, state = self.pair.predict(pair_obs.astype(np.float32), state, starts, deterministic)
        led = np.isfinite(leader_gap)  # without a leader nothing caps the pair agent
        u_follow = np.where(led, self.follow.accel(rows[:, 0, V], leader_gap, np.where(led, leader_v, 0.0)), np.inf)
        u = np.minimum(np.asarray(u_pair, np.float64).reshape(-1), u_follow)
        lo, hi = self.traffic.scenario.cav_accel
        actions = np.clip(u, lo, hi).astype(np.float32).reshape(-1, 1)
        return (actions[0] if single else actions), state

    def read(self, rows: np.ndarray, seen: Neighbours | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """From traffic observations (N, 1 + k, 6) (and their :class:`Neighbours`, if read
        already): the pair observations (N, 6) of the ego and its conflict partner, and the gap
        to its leader (m, ``inf`` without one) and its speed."""
        seen = Neighbours(rows, self.traffic) if seen is None else seen
        partner = seen.partners(1)[:, 0]
        n = np.arange(len(rows))
        has_partner = np.isfinite(seen.rank[n, partner])
        hdv = np.where(
            has_partner[:, None],
            np.stack([seen.z[n, partner], seen.v[n, partner], rows[n, 1 + partner, U]], axis=1),
            NO_PARTNER,
        )
        pair_obs = np.concatenate([rows[:, 0][:, [Z, V, U]], hdv], axis=1)
        gap, v_lead = seen.leader(partner, has_partner)
        return pair_obs, gap, v_lead


def load_traffic_agent(
    name: str, env=None, config: TrafficConfig | dict | None = None, **kwargs: Any
) -> TrafficAgent | Agent:
    """The registered agent ``name`` (with ``kwargs``, as :func:`~agents.registry.load_agent`
    takes them) driving the ego of the traffic env ``env``, or of the traffic ``config``: a pair
    agent behind :class:`TrafficAgent`, or an agent of the traffic's own observation
    (``ppo-traffic``) as it is."""
    traffic = traffic_config_of(name, env, config)
    if agent_spec(name).traffic:  # it reads the traffic observation itself
        return load_agent(name, config=traffic, **kwargs)
    return TrafficAgent(load_agent(name, config=traffic.scenario, **kwargs), traffic)
