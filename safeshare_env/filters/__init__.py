"""Safety filters (input laws) and their registry."""

from __future__ import annotations

from typing import Any

from .._validation import check_keywords
from .base import FILTERS, REGIONS, InputLaw, InterventionEvent, make_filter, register_filter
from .output_feedback import OutputFeedbackLaw
from .shared_control import SHARED_CONTROL_DEFAULTS, SharedControlLaw

__all__ = [
    "FILTERS",
    "REGIONS",
    "InputLaw",
    "InterventionEvent",
    "SharedControlLaw",
    "OutputFeedbackLaw",
    "SHARED_CONTROL_DEFAULTS",
    "make_filter",
    "register_filter",
]


#: keywords every shared-control law takes
_LAW_KEYWORDS = [
    *SHARED_CONTROL_DEFAULTS, "delta", "guard", "face_hysteresis", "row_coordinates", "release", "release_horizon",
    "dwell",
]


def _state_filter(env: Any, num_envs: int = 1, **kwargs: Any) -> SharedControlLaw:
    check_keywords(kwargs, _LAW_KEYWORDS, "the 'state' filter")
    return SharedControlLaw(env.system, env.set, env.control_dt, num_envs, **kwargs)


def _output_filter(env: Any, num_envs: int = 1, **kwargs: Any) -> OutputFeedbackLaw:
    check_keywords(kwargs, [*_LAW_KEYWORDS, "observer_poles", "initial_error_bound"], "the 'output' filter")
    return OutputFeedbackLaw(env.system, env.set, env.control_dt, num_envs, **kwargs)


register_filter("state", _state_filter)
register_filter("output", _output_filter)

from . import baselines  # noqa: E402,F401  (registers "cbf" and "projection")
