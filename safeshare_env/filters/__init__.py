"""Safety filters (input laws) and their registry."""

from __future__ import annotations

from .base import (
    FILTERS, REGIONS, InputLaw, InterventionEvent, class_factory, filter_keywords, make_filter, register_filter,
)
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
    "class_factory",
    "filter_keywords",
    "make_filter",
    "register_filter",
]


register_filter("state", class_factory(SharedControlLaw, "the 'state' filter"))
register_filter("output", class_factory(OutputFeedbackLaw, "the 'output' filter"))

from . import baselines  # noqa: E402,F401  (registers "cbf" and "projection")
