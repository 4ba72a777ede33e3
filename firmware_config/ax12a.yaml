# AX-12A provisioning: the control-table settings `robotctl firmware apply` writes to every servo
# of a robot (`robotctl firmware diff|apply|verify --port P --robot FILE [--firmware THIS_FILE]`).
# Keys are control-table item names (ROBOTIS e-manual, AX-12A, Protocol 1.0), values raw register
# units. `apply` reads every item back first and writes only the ones that differ: EEPROM items
# (addresses 0..23) wear with each write; RAM items (24..49) go back to the factory values at
# power-up (those below are the factory values); a firmware file with other RAM values needs
# `robotctl firmware apply --area ram` after every power-up (`run` does not write them).

model_number: 12                  # refuse to provision anything that is not an AX-12A

# Each joint's CW/CCW angle limits are its min_ticks/max_ticks from the robot config, so the
# servo itself refuses a goal outside the joint's range (it raises the angle-limit alarm).
angle_limits_from_robot: true

settings:
  # --- EEPROM ---
  return_delay_time: 0            # reply at once (2 us units; factory 250 = 0.5 ms per reply)
  status_return_level: 2          # answer every instruction: robotctl confirms each write
  max_torque: 1023                # full torque at power-up (torque_limit starts from this)
  temperature_limit: 70           # overheating alarm above 70 deg C (factory)
  min_voltage_limit: 60           # input-voltage alarm below 6.0 V (0.1 V units; factory)
  max_voltage_limit: 140          # ... and above 14.0 V (factory): the 12 V supply sits inside
  alarm_led: 37                   # blink on input voltage (1) + overheating (4) + overload (32)
  shutdown: 36                    # torque off on overheating (4) + overload (32)
  baud_rate: 1                    # 2 Mbps / (1 + 1) = 1 Mbps; written last on each servo
  # --- RAM (reset at power-up) ---
  cw_compliance_margin: 1         # dead band around the goal, ticks
  ccw_compliance_margin: 1
  cw_compliance_slope: 32         # torque ramp near the goal (levels 2, 4, 8, 16, 32, 64, 128)
  ccw_compliance_slope: 32
  punch: 32                       # minimum current to start moving (32..1023)
