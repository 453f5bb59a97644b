"""The MuJoCo simulation: UR5, gripper and elastic branch, and executing a plan on them.

Holds the robot and branch assets and scene, a branch file compiled into the chain, pinocchio kinematics,
the pose servo, the F/T sensor, the force stop, the executor (``Simulation.follow``), the 3D-viewer topics
and offscreen video.

May import: ``planning``, ``model``, ``config``, ``geometry``, ``io``, ``errors``.
"""
