"""robot_ctl.config"""
