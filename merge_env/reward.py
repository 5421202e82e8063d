"""The per-step reward of docs/specification.md, section 4, split into its terms."""

from __future__ import annotations

from merge_env.config import MergeRampConfig

REWARD_TERMS = ("control", "speed", "unsafe", "collision")
"""Keys of ``info["reward_terms"]``; the reward is their sum."""


def reward_terms(u1, v1_next, distance, config: MergeRampConfig) -> dict:
    """The reward's terms for a step that applied ``u1`` (m/s^2) and ended at speed ``v1_next``.

    ``distance`` is the conflict distance after the step, m.  Works on floats and on arrays.
    """
    r = config.reward
    dv = v1_next - config.reward_v_max
    return {
        "control": -r.omega1 * u1 * u1 / r.scale,
        "speed": -r.omega2 * dv * dv / r.scale,
        "unsafe": -r.unsafe_penalty * (distance < config.r_safe),
        "collision": -r.collision_penalty * (distance < config.r_collision),
    }


def total_reward(terms: dict):
    """The reward: the sum of its terms (floats or arrays)."""
    return terms["control"] + terms["speed"] + terms["unsafe"] + terms["collision"]
