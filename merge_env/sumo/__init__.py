"""MergeRampSumo-v0: the scenario co-simulated with Eclipse SUMO, whose driver models drive the HDV.

Needs the ``sumo`` extra (``pip install -e ".[sumo]"``: the ``eclipse-sumo`` binaries and
``libsumo``); :func:`require_libsumo` names it when it is missing.
"""

from __future__ import annotations

from typing import Any

EXTRA_HINT = 'MergeRampSumo-v0 needs the sumo extra: pip install -e ".[sumo]" (eclipse-sumo and libsumo)'


def require_libsumo() -> Any:
    """The ``libsumo`` module, or an ImportError that names the extra to install."""
    try:
        import libsumo
    except ImportError:
        raise ImportError(EXTRA_HINT) from None
    return libsumo


def sumo_home() -> str:
    """The directory of the SUMO installation the ``eclipse-sumo`` package brings."""
    try:
        import sumo
    except ImportError:
        raise ImportError(EXTRA_HINT) from None
    return sumo.SUMO_HOME
