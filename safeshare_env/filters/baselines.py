"""Registration of the baseline safety filters: ``"cbf"`` (CBF-QP), ``"projection"`` (myopic) and
``"hj"`` (least restrictive, on the HJ viability kernel; the extra ``.[hj]`` solves its grid).

``gym.make("safeshare/Box-v0", safety_filter="cbf", filter_kwargs={"k1": 10.0, "k0": 25.0})``.
"""

from __future__ import annotations


from .base import class_factory, register_filter
from .cbf import CBFFilter
from .hj import HJFilter, hj_factory
from .projection import ProjectionFilter

__all__ = ["CBFFilter", "EXTRA_FILTERS", "HJFilter", "ProjectionFilter"]

#: filters that need an optional extra (``pip install -e ".[<extra>]"``) and a declared input bound, by
#: name: the generic tests over every filter leave them to their own tests (``tests/test_hj.py``)
EXTRA_FILTERS: dict[str, str] = {"hj": "hj"}

register_filter("cbf", class_factory(CBFFilter))
register_filter("projection", class_factory(ProjectionFilter))
register_filter("hj", hj_factory)
