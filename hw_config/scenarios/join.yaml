# Thesis reference run (chapter 5): 30 s (300 steps of 0.1 s), constant leader set-point.
# Written at ROBOT scale (the demo's scale): speeds in m/s, times in s.
# For a full-scale fleet use LeaderProfile.scaled(20) (speeds x 20, times unchanged).
kind: scenario
name: join
duration_s: 30
seed: 0
leader:
  kind: constant
  speed_mps: 0.65        # = v_lead of the robot-scale fleets (13 m/s / 20)
# No start_gaps_m / start_speeds_mps: the fleet's thesis start is used
# (gaps 0.65 m then 0.75 m, everyone at its set-point).
