"""robot_ctl.analysis"""
