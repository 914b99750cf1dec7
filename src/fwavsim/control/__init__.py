"""Controllers and references behind the :class:`Controller` and :class:`Reference` protocols."""

from fwavsim.control.base import Controller, Reference, ReferenceSample
from fwavsim.control.hover import HoverPID, OpenLoop
from fwavsim.control.reference import HoverReference, WaypointReference

__all__ = [
    "Controller",
    "HoverPID",
    "HoverReference",
    "OpenLoop",
    "Reference",
    "ReferenceSample",
    "WaypointReference",
]
