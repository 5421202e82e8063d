"""The models shipped inside the package, found by name with no training and no network."""

from __future__ import annotations

from pathlib import Path
from typing import Any

MODELS_DIR = Path(__file__).parent / "models"
AIS_MODELS = {
    "safe": "ais-safe.pt",
    "exploratory": "ais-exploratory.pt",
    # trained on 8000 episodes each, within 1.02 times the Bayes floor (docs/ais.md)
    "safe-8000": "ais-safe-8000.pt",
    "exploratory-8000": "ais-exploratory-8000.pt",
    # trained on both 8000-episode datasets, within 1.02 times the floor on either strategy's data
    "mixed": "ais-mixed.pt",
    "safe-paper": "ais-safe-paper.pt",
    "exploratory-paper": "ais-exploratory-paper.pt",
    "safe-plan": "ais-safe-plan.pt",
    "exploratory-plan": "ais-exploratory-plan.pt",
    # trained on 2000 exploratory episodes against SUMO's drivers (docs/sumo.md)
    "sumo": "ais-sumo.pt",
    # 2000 exploratory episodes against IDM drivers; and IRL, IDM and SUMO drivers' 2000 each (docs/ais.md)
    "idm": "ais-idm.pt",
    "families": "ais-families.pt",
    # IRL, IDM and SUMO drivers' 6000 exploratory episodes each (docs/ais.md)
    "families-6000": "ais-families-6000.pt",
    # H = 20 (4 s) instead of the paper's 10, for an MPC of that horizon (docs/ais.md)
    "safe-h20": "ais-safe-h20.pt",
    "exploratory-h20": "ais-exploratory-h20.pt",
}
SB3_MODELS = ("ppo", "sac", "ppo-traffic")  # policy directories written by merge-ramp train-sb3


def ais_path(name_or_path: str) -> Path:
    """The checkpoint file of a shipped AIS model name, or ``name_or_path`` itself."""
    if name_or_path in AIS_MODELS:
        return MODELS_DIR / AIS_MODELS[name_or_path]
    path = Path(name_or_path)
    if not str(name_or_path) or not path.is_file():
        raise ValueError(f"unknown AIS model {name_or_path!r}: not a file, nor one of the shipped {sorted(AIS_MODELS)}")
    return path


def load_ais(name_or_path: str) -> Any:
    """A shipped AIS model by name (``safe``, ``exploratory``, ``safe-paper``, ...) or a checkpoint path."""
    from agents.ais_model import load_checkpoint  # torch: imported when a model is needed

    return load_checkpoint(ais_path(name_or_path))[0]


def sb3_policy_dir(name: str) -> Path:
    """The directory of a shipped PPO or SAC policy (``ppo``, ``sac``, ``ppo-traffic``)."""
    if name not in SB3_MODELS:
        raise ValueError(f"unknown SB3 model {name!r}; shipped: {list(SB3_MODELS)}")
    return MODELS_DIR / name
