"""Safety filters (input laws) and their registry."""

from __future__ import annotations

from typing import Any

from .._validation import check_keywords
from .base import FILTERS, InputLaw, InterventionEvent, make_filter, register_filter
from .shared_control import SHARED_CONTROL_DEFAULTS, SharedControlLaw
from .wrapper import SafetyFilter, SharedControlFilter

__all__ = [
    "FILTERS",
    "InputLaw",
    "InterventionEvent",
    "SafetyFilter",
    "SharedControlFilter",
    "SharedControlLaw",
    "SHARED_CONTROL_DEFAULTS",
    "make_filter",
    "register_filter",
]


def _state_filter(env: Any, num_envs: int = 1, **kwargs: Any) -> SharedControlLaw:
    check_keywords(kwargs, [*SHARED_CONTROL_DEFAULTS, "lookahead", "guard", "face_hysteresis"], "the 'state' filter")
    return SharedControlLaw(env.system, env.set, env.control_dt, num_envs, **kwargs)


register_filter("state", _state_filter)
