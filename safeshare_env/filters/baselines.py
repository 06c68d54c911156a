"""Registration of the baseline safety filters: ``"cbf"`` (CBF-QP) and ``"projection"`` (myopic).

``gym.make("safeshare/Box-v0", safety_filter="cbf", filter_kwargs={"k1": 10.0, "k0": 25.0})``.
"""

from __future__ import annotations

from typing import Any

from .._validation import check_keywords
from .base import register_filter
from .cbf import CBF_DEFAULTS, CBFFilter
from .projection import PROJECTION_DEFAULTS, ProjectionFilter

__all__ = ["CBFFilter", "ProjectionFilter"]

#: keywords both QP filters take
_QP_KEYWORDS = ["u_max", "slack_weight", "face_hysteresis"]


def _cbf_filter(env: Any, num_envs: int = 1, **kwargs: Any) -> CBFFilter:
    check_keywords(kwargs, [*CBF_DEFAULTS, *_QP_KEYWORDS], "the 'cbf' filter")
    return CBFFilter(env.system, env.set, env.control_dt, num_envs, **kwargs)


def _projection_filter(env: Any, num_envs: int = 1, **kwargs: Any) -> ProjectionFilter:
    check_keywords(kwargs, [*PROJECTION_DEFAULTS, *_QP_KEYWORDS], "the 'projection' filter")
    return ProjectionFilter(env.system, env.set, env.control_dt, num_envs, **kwargs)


register_filter("cbf", _cbf_filter)
register_filter("projection", _projection_filter)
