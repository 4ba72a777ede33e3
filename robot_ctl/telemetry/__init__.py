"""robot_ctl.telemetry"""
