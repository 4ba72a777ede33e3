"""robot_ctl.control"""
