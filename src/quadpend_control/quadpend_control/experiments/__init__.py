"""The experiment engine: sweep specs, their expansion into runs, execution, results, report, tuning.

Pure Python (no rclpy): every run is a headless run (``quadpend_control.runner.headless``), so a sweep never
starts DDS. docs/experiments.md is the user guide.
"""
