"""robot_ctl.record"""
