"""Frames and rotations: quaternion conversions, SLERP by arc length, unit vectors; polylines, and a
branch's centreline (a spline through control points, by arc length).

numpy (and scipy's splines), shared by the config, the model, the planners and the simulation.

May import: ``branchbench.errors`` only.
"""
