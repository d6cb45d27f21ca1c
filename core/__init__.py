"""Numerics of the 3-DOF lower-limb rehabilitation robot: model, plant, controllers,
trajectories, simulation, metrics and safety. No I/O, no web, no database."""

from core.vector_width import prefer_full_width

prefer_full_width()
