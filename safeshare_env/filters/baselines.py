"""Registration of the baseline safety filters: ``"cbf"`` (CBF-QP) and ``"projection"`` (myopic).

``gym.make("safeshare/Box-v0", safety_filter="cbf", filter_kwargs={"k1": 10.0, "k0": 25.0})``.
"""

from __future__ import annotations


from .base import class_factory, register_filter
from .cbf import CBFFilter
from .projection import ProjectionFilter

__all__ = ["CBFFilter", "ProjectionFilter"]

register_filter("cbf", class_factory(CBFFilter))
register_filter("projection", class_factory(ProjectionFilter))
