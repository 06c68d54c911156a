"""SafeShare: a benchmark of safety filters for learned and scripted operators.

Importing the package registers ``safeshare/Box-v0`` and ``safeshare/Obstacle-v0`` with Gymnasium,
and ``safeshare/<Env>-<filter>-v0`` (``safeshare/Box-state-v0``, ...) for every registered filter.
"""

from __future__ import annotations

from .env import SafeShareEnv
from .registration import filtered_id, register_ids
from .filters import InputLaw, SharedControlLaw, make_filter, register_filter
from .wrappers import SafetyFilter, SharedControlFilter
from .sets import AdmissibleSet, Polytope
from .system import LinearMechanicalSystem

__version__ = "0.1.0"

__all__ = [
    "AdmissibleSet",
    "InputLaw",
    "LinearMechanicalSystem",
    "Polytope",
    "SafeShareEnv",
    "SafetyFilter",
    "SharedControlFilter",
    "SharedControlLaw",
    "filtered_id",
    "make_filter",
    "register_filter",
    "register_ids",
]

register_ids()  # the base ids and safeshare/<Env>-<filter>-v0 for every registered filter
