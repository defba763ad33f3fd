"""Swing-damping controllers (LQR with integral action, MPC with a disturbance estimator)."""
