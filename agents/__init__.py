"""Operators for SafeShare: scripted humans and adversaries, one ``predict`` interface."""

from .adversaries import BangBang, VelocityPusher, WallPusher
from .base import OPERATORS, Operator, ScriptedOperator, make_operator, register_operator

__all__ = [
    "OPERATORS",
    "Operator",
    "ScriptedOperator",
    "make_operator",
    "register_operator",
    "BangBang",
    "VelocityPusher",
    "WallPusher",
]
