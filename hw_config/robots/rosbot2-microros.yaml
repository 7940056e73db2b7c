# Husarion ROSbot 2 / 2 PRO / 2R CORE2 with the ROS 2 micro-ROS firmware (husarion/rosbot_ros2_firmware
# 0.x, commit 2f0351a), SI units throughout. Same robot as rosbot2.yaml; the firmware differs:
# Micro XRCE-DDS at 576000 baud (mbed_app.json), the board is the XRCE client, the stack the agent;
# _motors_response (wheel angles) every 50 ms, the ranges every 200 ms, the battery every 400 ms.
# Its drive (RosbotDrive: 1.5 m/s^2 ramp, 1.0 m/s cap, 1 s watchdog) is the one of 0.13.
kind: robot
name: rosbot2-microros
firmware: "micro-ros-0.x"

# Body
mass_kg: 2.8
body_length_m: 0.20
body_width_m: 0.15

# Drive train: 48 encoder counts x 34.014 gear ratio = 1632.7 ticks per wheel turn.
wheel_diameter_m: 0.085
track_width_m: 0.215
encoder_ticks_per_rev: 1632.7

# Firmware speed loop: wheel PID at 100 Hz, set-point ramp 1.5 m/s^2, cap 1.0 m/s.
max_speed_mps: 1.0
ramp_mps2: 1.5
pid_rate_hz: 100
# Traction limit: about 0.6 g (rubber tyres on a smooth floor or track panel,
# friction coefficient ~0.6): 0.6 * 9.81 = 5.9 m/s^2. Above the ramp, so the
# firmware ramp, not grip, normally bounds acceleration; grip matters in collisions.
traction_accel_mps2: 5.9
# cmd_vel watchdog: motors stop after this long without a command.
watchdog_s: 1.0

# CORE2 <-> computer UART (Micro XRCE-DDS stream framing, no flow control).
serial_device: /dev/ttyS1
serial_baud: 576000
# _motors_response flows as soon as the session is up (no config service).
joint_states_default_on: true

# Published topic rates (Hz).
rates_hz:
  velocity: 20
  pose: 20
  joint_states: 20
  range: 5
  battery: 2.5

# VL53L0X time-of-flight sensors. Shared reading model (each sensor may override a field):
# declared range 0.03-0.90 m, ~25 deg field of view, ~5 mm noise; a failed read
# reports -1 (fail_rate = probability per reading, 0 by default); nothing in range reports 8.19 m.
range_sensor_defaults:
  min_m: 0.03
  max_m: 0.90
  fov_deg: 25.0
  noise_m: 0.005
  fail_rate: 0.0
  no_target_m: 8.19

# Mount poses in the robot frame (x forward, y left, yaw counter-clockwise from +x, degrees).
# Fronts point slightly outward; rears mirror them and look backwards (180 -/+ 12.5 deg).
range_sensors:
  fl: {x_m: 0.0926, y_m: 0.05, yaw_deg: 12.5}
  fr: {x_m: 0.0926, y_m: -0.05, yaw_deg: -12.5}
  rl: {x_m: -0.0926, y_m: 0.05, yaw_deg: 167.5}
  rr: {x_m: -0.0926, y_m: -0.05, yaw_deg: 192.5}

# The robot's own computer: a Tinker Board (RK3288) on the ROSbot 2, emulated on other hosts
# (docs/robot-cpu.md); a ROSbot 2R carries a Raspberry Pi 4 instead (docs/firmware.md).
cpu:
  profile: tinker-board
