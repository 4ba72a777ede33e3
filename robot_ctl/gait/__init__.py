"""robot_ctl.gait"""
