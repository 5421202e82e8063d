"""The recommended agent: the learned model where the driver fits it, the right of way where not.

Each episode starts as the shielded AIS agent (``impc-ais-safe-shielded``'s MPC with the AIS
model's predictions, every action verified against particles of the IRL posterior,
:mod:`agents.shield`). That posterior also tests its own fit (the mismatch test of
:class:`~agents.bayes.PosteriorConfig`): once the driver's actions have stayed outside what every
particle explains for ``mismatch_steps`` informative steps in a row, the driver is taken to be no
IRL driver, the shield's hypotheses no longer describe it, and the episode switches for good to
IDM car-following that goes first or yields unmistakably (:mod:`agents.yielding`). With ``pace``,
before the test fires the fallback's action is taken wherever it is faster than the shielded
MPC's and the shield verifies it followed by hard braking: the MPC, predicting an IRL driver,
brakes early for drivers that would yield to the main road. Every action,
the MPC's too, passes the right-of-way guard (:mod:`agents.right_of_way`), which assumes nothing
of the driver but the responsibility rule: the CAV commits only while the ramp vehicle can still
stop.
"""

from __future__ import annotations

import numpy as np

from agents.base import Agent
from agents.impc import IterativeMPCAgent
from agents.right_of_way import RightOfWayGuard
from agents.shield import PosteriorDrivers


class RobustAgent(Agent):
    """The shielded MPC while the driver fits its posterior, a fallback once it does not, guarded.

    Args:
        mpc: an MPC agent shielded by the posterior (:class:`~agents.shield.PosteriorDrivers`)
            with the mismatch test on.
        fallback: the agent whose actions are applied once an episode's driver is outside the
            posterior.
        guard: the right-of-way guard on every action applied.
        pace: before the mismatch test fires, take the fallback's action where it is faster than
            the MPC's and the shield verifies it (:meth:`~agents.shield.SafetyShield.prefer`).
    """

    def __init__(self, mpc: IterativeMPCAgent, fallback: Agent, guard: RightOfWayGuard, pace: bool = False):
        super().__init__(mpc.config)
        if mpc.shield is None or not isinstance(mpc.shield.hypotheses, PosteriorDrivers):
            raise ValueError("RobustAgent needs an MPC agent shielded by the posterior")
        if not mpc.shield.hypotheses.config.mismatch_steps:
            raise ValueError("RobustAgent needs the posterior's mismatch test on (mismatch_steps >= 1)")
        self.mpc, self.fallback, self.guard, self.pace = mpc, fallback, guard, bool(pace)
        self.last_info: dict = {}

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        planned = self.mpc.act(observations, episode_start)
        outside = self.mpc.shield.hypotheses.mismatch.copy()
        proposed = self.fallback.act(observations, episode_start)  # every env: it may keep state
        if self.pace:
            faster = np.flatnonzero(~outside & (proposed > planned))
            taken = faster[self.mpc.shield.prefer(observations, proposed[faster], faster)]
            planned[taken] = proposed[taken]
        # the guard on every action: before the test fires the shield verifies against IRL
        # particles only, and a driver outside the class can look like one for seconds
        actions = self.guard.filter(observations, np.where(outside, proposed, planned))
        self.last_info = {**self.mpc.last_info, **self.guard.last_info, "driver_outside_posterior": outside}
        return actions
