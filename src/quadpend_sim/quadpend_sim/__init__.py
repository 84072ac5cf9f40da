"""quadpend_sim: plant model, trajectory, metrics and the simulator / trajectory / recorder nodes."""

__version__ = "0.1.0"
