"""robot_ctl.mocap"""
