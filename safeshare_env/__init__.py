"""SafeShare: a benchmark of safety filters for learned and scripted operators.

Importing the package registers ``safeshare/Box-v0`` and ``safeshare/Obstacle-v0`` with Gymnasium.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from .env import SafeShareEnv
from .filters import InputLaw, SafetyFilter, SharedControlFilter, SharedControlLaw, make_filter, register_filter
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
    "make_filter",
    "register_filter",
]

if "safeshare/Box-v0" not in registry:
    register(
        id="safeshare/Box-v0",
        entry_point="safeshare_env.registration:make_box",
        vector_entry_point="safeshare_env.registration:vector_box",
        max_episode_steps=200,
    )
if "safeshare/Obstacle-v0" not in registry:
    register(
        id="safeshare/Obstacle-v0",
        entry_point="safeshare_env.registration:make_obstacle",
        vector_entry_point="safeshare_env.registration:vector_obstacle",
        max_episode_steps=240,
    )
