"""The simulator service: pybullet quadrotor, its low-level controller, failsafe and collision events."""
