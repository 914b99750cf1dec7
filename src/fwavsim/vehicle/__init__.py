"""The vehicle: wing geometry, kinematics, wingbeat commands and the MjSpec model builder."""

from fwavsim.vehicle.builder import VehicleModel, build_vehicle
from fwavsim.vehicle.kinematics import WingbeatCommand

__all__ = ["VehicleModel", "WingbeatCommand", "build_vehicle"]
