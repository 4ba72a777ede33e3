# Robot config: 6-module centipede robot (three AX-12A per module, one U2D2, Protocol 1.0).
# Check it with `robotctl config check firmware_config/robot_n6.yaml`. For your own robot, copy
# it, calibrate zero offsets, direction signs and limits on the real servos, and pass --robot FILE.
#
# Layout
#   Modules are listed head first: modules[0] is module 1 (the head). Key paths in error messages
#   are 0-based like this list (modules[3] is module 4).
#   Each module has a leg-lift joint and a leg-retraction joint. Body joint i sits at the front of
#   module i, between modules i-1 and i, so the head has none: 6 modules -> 17 servos.
#   Servo ids: module i has body 3i-2, lift 3i-1, retract 3i. Id 1 stays free on purpose: a new
#   AX-12A ships as id 1, so a spare on the bus never collides with a robot servo
#   (`robotctl firmware set-id --port P --from 1 --to ID` gives it its place).
#
# Joint angles (rad inside robotctl; SI units, degrees only in *_deg keys) and their signs
#   body    = alpha_i, the paper's body wave; > 0 turns module i counter-clockwise (seen from
#             above, toward +y, the left) relative to module i-1.
#   retract = theta_l, the paper's left-leg excursion; > 0 swings the left foot forward (toward
#             the head). The rigid leg pair turns on this one servo, so the right foot's excursion
#             is -theta_l, which equals the paper's theta_r exactly when the duty factor D = 0.5.
#   lift    = tilt of the rigid leg pair about the module's long axis; > 0 presses the left
#             (+y) foot down and raises the right one. The gait commands +lift_angle when only
#             the left foot is in stance, -lift_angle when only the right one is, and 0 (both
#             feet down) when both or neither are.
#   Per joint: ticks = zero_offset_ticks + direction * angle / RAD_PER_TICK (300 deg over
#   0..1023 ticks, 512 = centre, ticks grow counter-clockwise seen from the horn). Set
#   direction: -1 where a servo is mounted so that its ticks shrink as the angle grows.
#   min_ticks/max_ticks are the joint limits: a gait that would leave them is refused before
#   any servo moves (never clipped), and `robotctl firmware apply` writes them as the servo's
#   CW/CCW angle limits. These defaults: body +-95 deg, lift +-35 deg, retract +-70 deg.

name: centipede-n6
n_modules: 6
lift_angle_deg: 20            # leg-pair tilt for stance/swing, degrees

geometry:                     # metres and kilograms; used by the model and the collision check
  module_length_m: 0.17       # module pitch: body joint to body joint
  leg_length_m: 0.12          # retraction axis to foot tip, each side (the paper's 12 cm legs)
  body_width_m: 0.06          # module body width (collision envelope)
  leg_width_m: 0.012          # leg thickness: diameter of each leg's collision capsule
  leg_mount_x_m: 0.0          # retraction axis from the module centre, + toward the head
  mass_kg: 1.50               # whole robot

safety:
  collision_clearance_m: 0.005   # legs and bodies of neighbouring modules must stay this far apart
  max_joint_speed_deg_s: 600     # deg/s slew limit, every joint (684 at most; the motor turns 354)

modules:
  # module 1 (head): no body joint
  - lift:    {servo_id:  2, zero_offset_ticks: 512, direction: 1, min_ticks: 393, max_ticks: 631}
    retract: {servo_id:  3, zero_offset_ticks: 512, direction: 1, min_ticks: 273, max_ticks: 751}
  # module 2
  - body:    {servo_id:  4, zero_offset_ticks: 512, direction: 1, min_ticks: 188, max_ticks: 836}
    lift:    {servo_id:  5, zero_offset_ticks: 512, direction: 1, min_ticks: 393, max_ticks: 631}
    retract: {servo_id:  6, zero_offset_ticks: 512, direction: 1, min_ticks: 273, max_ticks: 751}
  # module 3
  - body:    {servo_id:  7, zero_offset_ticks: 512, direction: 1, min_ticks: 188, max_ticks: 836}
    lift:    {servo_id:  8, zero_offset_ticks: 512, direction: 1, min_ticks: 393, max_ticks: 631}
    retract: {servo_id:  9, zero_offset_ticks: 512, direction: 1, min_ticks: 273, max_ticks: 751}
  # module 4
  - body:    {servo_id: 10, zero_offset_ticks: 512, direction: 1, min_ticks: 188, max_ticks: 836}
    lift:    {servo_id: 11, zero_offset_ticks: 512, direction: 1, min_ticks: 393, max_ticks: 631}
    retract: {servo_id: 12, zero_offset_ticks: 512, direction: 1, min_ticks: 273, max_ticks: 751}
  # module 5
  - body:    {servo_id: 13, zero_offset_ticks: 512, direction: 1, min_ticks: 188, max_ticks: 836}
    lift:    {servo_id: 14, zero_offset_ticks: 512, direction: 1, min_ticks: 393, max_ticks: 631}
    retract: {servo_id: 15, zero_offset_ticks: 512, direction: 1, min_ticks: 273, max_ticks: 751}
  # module 6 (tail)
  - body:    {servo_id: 16, zero_offset_ticks: 512, direction: 1, min_ticks: 188, max_ticks: 836}
    lift:    {servo_id: 17, zero_offset_ticks: 512, direction: 1, min_ticks: 393, max_ticks: 631}
    retract: {servo_id: 18, zero_offset_ticks: 512, direction: 1, min_ticks: 273, max_ticks: 751}
