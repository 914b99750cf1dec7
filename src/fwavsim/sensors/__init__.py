"""Sensors sampled on their own clocks: the :class:`Sensor` protocol, the MEMS IMU."""

from fwavsim.sensors.base import Sensor, SensorClock
from fwavsim.sensors.imu import IMU_PRESETS, ImuNoise, ImuNoiseModel, ImuSensor

__all__ = ["IMU_PRESETS", "ImuNoise", "ImuNoiseModel", "ImuSensor", "Sensor", "SensorClock"]
