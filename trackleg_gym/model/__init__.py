"""Planar multibody models: specs, symbolic Lagrangian dynamics, contacts, URDF."""

from .robot import G, ContactRows, Dynamics, Mode, Robot
from .spec import TRACK_MODELS, EllipseShape, Joint, Link, Rod, RobotSpec, Wheel

__all__ = [
    "G",
    "ContactRows",
    "Dynamics",
    "Mode",
    "Robot",
    "TRACK_MODELS",
    "EllipseShape",
    "Joint",
    "Link",
    "Rod",
    "RobotSpec",
    "Wheel",
]
