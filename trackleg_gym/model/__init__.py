"""Planar multibody models: specs, symbolic Lagrangian dynamics, contacts, URDF."""

from .robot import ContactRows, Dynamics, G, Mode, Robot
from .spec import TRACK_MODELS, EllipseShape, Joint, Link, RobotSpec, Rod, Wheel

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
