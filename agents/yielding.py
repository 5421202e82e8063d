"""The robust agent's fallback: IDM car-following that either goes or yields unmistakably.

Against a driver the CAV has no model of, the danger is not either order at the merge but an
undecided one: both vehicles slowing for each other until they stand at the zone, then setting
off together. Following the ramp vehicle as a virtual leader (the ``idm`` CAV) decides nothing
when the ramp driver waits for the CAV, and SUMO's drivers, which yield to the main road, wait
for it for ever. This agent makes the order plain to the other driver:

- it goes first (full throttle) past a ramp vehicle that brakes or crawls only when, at full
  throttle, it would commit at ``pass_speed`` or more, and, unless it is level with that vehicle
  (ahead, or less than a vehicle length behind), at least ``race_margin`` s before the vehicle,
  holding its speed, could no longer stop before the zone (:meth:`wins_race`). Level with a
  braking driver it presses on even while the rule gives that driver the way, at the edge of
  what the right-of-way guard lets it stop from, so as to go as soon as the driver can stop;
- otherwise, while the ramp vehicle short of the conflict point has the right of way (it can no
  longer stop before the zone under the responsibility rule,
  :func:`~merge_env.responsibility.ramp_committed`) or yields (it brakes, or moves at under
  :data:`CREEP`), it is the CAV's leader, one behind the CAV too (the CAV then drops back), with
  ``yield_gap`` added to the jam distance when it yields, so that a driver waiting for the CAV
  sees it stand well back and goes first;
- a CAV waiting for it stands still instead of creeping up at a walking pace (a SUMO driver was
  seen to wait for a CAV creeping towards the junction, and to go once it stood);
- once the ramp vehicle has stood before the zone for ``patience`` s while the CAV stood, the CAV
  passes it (a standing vehicle can stop, so the rule allows it);
- a ramp vehicle ahead that neither yields nor is passed, or one past the conflict point, is
  followed as on one road (a driver that ignores the CAV is followed, as by ``idm``).

Nothing here assumes the driver's model; whether the CAV may commit is still the right-of-way
guard's to decide (:class:`~agents.right_of_way.RightOfWayGuard`), which the robust agent puts
on every action of this one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.baselines import IDMAgent, IDMParams
from merge_env.config import MergeRampConfig
from merge_env.dynamics import bounded_step
from merge_env.responsibility import cav_committed, ramp_committed

STANDING = 1e-3  # m/s: a vehicle slower than this stands (observations are float32)
BRAKING = -0.1  # m/s^2: an HDV decelerating harder than this brakes
CREEP = 1.0  # m/s: a waiting CAV slower than this, told to accelerate less than CREEP_ACCEL, stops
CREEP_ACCEL = 0.5  # m/s^2


@dataclass(frozen=True)
class YieldConfig:
    """How the fallback yields.

    Attributes:
        yield_gap: extra gap to an HDV that yields, m, on top of the IDM's jam distance: far
            enough back that a SUMO driver waiting for the CAV goes first (CHANGELOG.md).
        patience: how long an HDV may stand before the zone while the CAV stands before the CAV
            goes, s.
        race_margin: how much sooner than the HDV the CAV must be able to commit to go first
            past a yielding HDV, s.
        race_horizon: how far ahead that race is looked at, s.
        pass_speed: the least speed at which the CAV goes first that way, m/s: a driver waiting
            at its line may set off as the CAV reaches the conflict point, and a slow CAV is then
            still near it.
    """

    yield_gap: float = 30.0
    patience: float = 2.0
    race_margin: float = 0.5
    race_horizon: float = 6.0
    pass_speed: float = 8.0

    def __post_init__(self) -> None:
        for name in ("yield_gap", "patience", "race_margin", "race_horizon", "pass_speed"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0.0):
                raise ValueError(f"YieldConfig.{name} must be a finite number >= 0, got {value!r}")


class YieldingIDMAgent(IDMAgent):
    """IDM car-following that goes first or yields unmistakably (see the module's docstring).

    Args:
        config: the scenario (its conflict zone and its right-of-way rule).
        params: the IDM's parameters.
        yielding: how it yields (:class:`YieldConfig`).
    """

    def __init__(self, config: MergeRampConfig, params: IDMParams | None = None, yielding: YieldConfig | None = None):
        super().__init__(config, params)
        self.yielding = yielding or YieldConfig()
        self._rule = config.right_of_way_args
        self._stood = np.zeros(0)  # s the HDV has stood before the zone while the CAV stood, per env
        self._going = np.zeros(0, bool)  # out of patience: passing the standing HDV, per env

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        z1, v1, _, z2, v2, a2 = np.asarray(observations, np.float64).T
        rule, dt = self._rule, self.config.dt
        if len(self._stood) != len(z1):
            self._stood, self._going = np.zeros(len(z1)), np.zeros(len(z1), bool)
        start = np.asarray(episode_start, bool)
        both_stand = (v2 < STANDING) & (z2 < rule.zone_lo) & (v1 < STANDING)
        self._stood = np.where(both_stand, np.where(start, 0.0, self._stood) + dt, 0.0)
        hdv_waits = (v2 < CREEP) & (z2 < rule.zone_lo)
        self._going = ((self._going & ~start) | (self._stood >= self.yielding.patience)) & hdv_waits

        ahead = z2 > z1
        short_of_point = z2 < 0.5 * (rule.zone_lo + rule.zone_hi)
        yields = (a2 < BRAKING) | (v2 < CREEP)
        has_way = ramp_committed(z2, v2, rule)
        level = z2 < z1 + self.params.vehicle_length  # the CAV leads, or is beside the HDV
        race = short_of_point & yields & (~has_way | level)  # only these may go first: look at them alone
        race[race] = self.wins_race(z1[race], v1[race], z2[race], v2[race], a2[race], level[race])
        passes = short_of_point & yields & (self._going | race)
        wait = short_of_point & ~passes & ~cav_committed(z1, v1, rule) & (has_way | yields)
        leader = wait | (ahead & ~passes)
        gap = np.where(leader, z2 - z1 - self.params.vehicle_length, np.inf)
        jam = np.where(wait & yields, self.params.min_gap + self.yielding.yield_gap, self.params.min_gap)
        u = np.where(passes, self.config.cav_accel[1], self.accel(v1, gap, v2, jam))
        return np.where(wait & (v1 < CREEP) & (u < CREEP_ACCEL), self.config.cav_accel[0], u)

    def wins_race(self, z1, v1, z2, v2, a2, level) -> np.ndarray:
        """Whether the CAV, at full throttle, commits at ``pass_speed`` or more and, unless it is
        ``level`` with the yielding HDV (ahead, or less than a vehicle length behind),
        ``race_margin`` s before that HDV, accelerating as it does now or holding its speed if it
        brakes, could no longer stop: the CAV may then go first, legally and fast. A level CAV
        needs no margin: the driver brakes beside it, and a CAV that brakes too leaves both
        standing at the zone (the right-of-way guard still holds it back while the rule gives the
        driver the way)."""
        c, rule = self.config, self._rule
        margin = round(self.yielding.race_margin / c.dt)
        cav_at = np.full(len(z1), np.inf)
        fast = np.zeros(len(z1), bool)
        hdv_at = np.where(ramp_committed(z2, v2, rule), 0.0, np.inf)
        for k in range(1, round(self.yielding.race_horizon / c.dt) + 1):
            z1, v1, _ = bounded_step(z1, v1, c.cav_accel[1], *c.cav_accel, *c.cav_speed, c.dt)
            z2, v2, _ = bounded_step(z2, v2, np.maximum(a2, 0.0), *c.hdv_accel, 0.0, np.inf, c.dt)
            commits = np.isinf(cav_at) & cav_committed(z1, v1, rule)
            cav_at, fast = np.where(commits, k, cav_at), np.where(commits, v1 >= self.yielding.pass_speed, fast)
            hdv_at = np.where(np.isinf(hdv_at) & ramp_committed(z2, v2, rule), k, hdv_at)
        return fast & (level | (cav_at + margin < hdv_at))
