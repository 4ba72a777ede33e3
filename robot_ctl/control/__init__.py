"""robot_ctl.control: the trial on the robot, between the gait and the bus.

- `jointmap`: gait targets (rad) ↔ servo order and goal ticks, per the robot config.
- `safety`: checks before motion (joint limits, the collision envelope, joint speed, servo
  settings) and the slew limiter.
- `ramps`: minimum-jerk moves into the gait and back to rest.
- `scheduler`, `realtime`, `stats`: the fixed-rate loop, its real-time settings and statistics.
- `cycle_table`: the gait's commands over one period of the schedule, computed before the loop.
- `trial`: `TrialRunner`, the whole lifecycle (checks, torque, ramps, gait, stop).
"""
