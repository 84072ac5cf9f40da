"""quadpend_control: inner PD, PD-PD outer loop, MPC + Kalman filter, headless runner, nodes and CLI."""

__version__ = "0.1.0"
