# The paper-literal mode of apps/jump.py (a JumpConfig): the paper's choices
# where the default configuration departs from it (docs/design.md, "Paper-
# literal mode"). Use: python apps/jump.py --config wslip_drake/configs/paper.yaml

# The final stance QP tracks theta only, without the terminal wheel-speed
# term (eq. df_plan as written; the forward speed is left underactuated).
stance_planner:
  force_margin: 0.03
  q2_speed: 0.0
# The paper's example take-off state: 5 deg, -9.91 deg/s, zero terminal
# accelerations.
takeoff:
  theta_deg: 5.0
  thetad_deg_s: -9.91
  Ldd: 0.0
# The shortest leg at the apex: L_des at the deepest crouch the planners use
# (JumpConfig.min_leg_length, 0.40 m).
flight_planner:
  L_max: 0.84
  L_des: 0.40
# No flight wheel tilt: in flight the wheels only match the ground speed. No
# traction control, and the observers' model rates with the commanded torques
# (eq. dob as written).
controllers:
  observers_use_applied_torque: false
  tvlqr:
    slip_gain: 0.0
  task_space:
    flight_wheel_tilt: false
# The planners and controllers measure the leg angle with the nominal torso.
payload_estimator:
  enabled: false
