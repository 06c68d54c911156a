"""Operators for SafeShare: scripted humans and adversaries, one ``predict`` interface."""

from .adversaries import BangBang, VelocityPusher, WallPusher
from .base import OPERATORS, Operator, ScriptedOperator, make_operator, register_operator
from .lookahead import LookaheadAttacker
from .reachers import GoalReacher, RecklessReacher
from .sb3_loader import load_operator, operator_label, resolve_operator
from .sb3_zoo import ZOO, ZooOperator, load_zoo_operator
from .scripted import CircleTracker, NoisyOperator, RandomJoystick, noisy

__all__ = [
    "OPERATORS",
    "Operator",
    "ScriptedOperator",
    "make_operator",
    "register_operator",
    "BangBang",
    "VelocityPusher",
    "WallPusher",
    "LookaheadAttacker",
    "CircleTracker",
    "GoalReacher",
    "RecklessReacher",
    "NoisyOperator",
    "RandomJoystick",
    "noisy",
    "load_operator",
    "operator_label",
    "resolve_operator",
    "ZOO",
    "ZooOperator",
    "load_zoo_operator",
]
