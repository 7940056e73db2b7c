# Leader emergency brake (Plexe-style braking test, and the AUTOTRAC failure mode:
# a purely decentralised follower reacts only to the robot ahead, so the rear ones collide).
# ROBOT scale: speeds m/s, accelerations m/s^2, times s.
# The leader cruises at v_lead, then from t = 10 s its set-point ramps down to 0 at
# 1.5 m/s^2 (the ROSbot firmware's ramp, so the hardest stop the board will follow)
# and holds 0 to the end. Under the /20 rule that is 30 m/s^2 at full scale: a
# deliberately harsher-than-physical stop.
kind: scenario
name: brake
duration_s: 30
seed: 0
leader:
  kind: brake
  speed_mps: 0.65          # cruise set-point before braking (m/s)
  brake_at_s: 10.0         # braking starts (s)
  brake_decel_mps2: 1.5    # set-point slope while braking (m/s^2); reaches 0 after ~0.43 s
