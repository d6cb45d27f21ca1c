"""Numerics of the 3-DOF lower-limb rehabilitation robot: model, plant, controllers,
trajectories, simulation, metrics and safety. No I/O, no web, no database."""
