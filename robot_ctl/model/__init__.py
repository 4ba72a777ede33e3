"""robot_ctl.model"""
