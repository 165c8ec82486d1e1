"""controllers: the ME-425 quadcopter and its MPC family (regulator, tracking, offset-free, NMPC)."""

from .mpc import LinearMPC, OffsetFreeMPC, SteadyStateTarget, TrackingMPC, steady_state_target
from .quadcopter import MPC_WAYPOINTS, SUBSYSTEMS, Quadcopter, QuadParams, mpc_reference

__all__ = ["LinearMPC", "MPC_WAYPOINTS", "OffsetFreeMPC", "QuadParams", "Quadcopter",
           "SUBSYSTEMS", "SteadyStateTarget", "TrackingMPC", "mpc_reference",
           "steady_state_target"]
