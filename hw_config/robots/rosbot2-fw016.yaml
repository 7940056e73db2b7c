# Husarion ROSbot 2.0 with the last ROS 1 CORE2 firmware, 0.16.2 (husarion/rosbot-stm32-firmware
# a37fec6, April 2023), SI units throughout. Same robot as rosbot2.yaml; the firmware differs:
# the IMU is announced as imu (sensor_msgs/Imu), BatteryState in the Noetic layout (ROS_NOETIC_MSGS=1),
# 525000 baud. joint_states stays off until EJSM 1, as in 0.13.
kind: robot
name: rosbot2-fw016
firmware: "0.16"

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

# CORE2 <-> Tinker Board UART (rosserial): rosserial-mbed's CORE2 override is 525000.
serial_device: /dev/ttyS1
serial_baud: 525000
# Firmware 0.13: joint_states is off until the host calls the config service (EJSM 1).
joint_states_default_on: false

# Published topic rates (Hz).
rates_hz:
  velocity: 20
  pose: 20
  joint_states: 20
  range: 10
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
