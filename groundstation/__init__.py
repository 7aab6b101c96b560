"""Perching ground station for the Crazyflie 2.1: nested ArUco target, Kalman filters, planner."""

__version__ = "0.1.0"
