# Thesis reference platoon at robot scale: every length and speed of the full-scale
# fleet divided by 20 (times unchanged), which fits a ROSbot's 1 m/s cap and 0.9 m sensors.
# The scaled QP's solution is the full-scale one / 20, so iteration counts are identical.
kind: fleet
name: platoon10-robot
scale: robot
robot: ../robots/rosbot2.yaml      # relative to this file's folder
robots: [r1, r2, r3, r4, r5, r6, r7, r8, r9, r10] # leader first

controller:
  horizon: 10          # N steps
  dt_s: 0.1            # step t (s)
  q_lead: 15           # leader speed weight
  q_follow: 11         # follower speed weight
  r: 1                 # input (acceleration) weight
  v_lead: 0.65         # leader speed set-point (m/s)
  v_follow: 0.78625    # follower speed set-point (m/s)
  v_platoon: 0.7       # leader speed cap (m/s)
  d_safe_m: 0.5        # minimum gap p_(i-1) - p_i (m)
  delta: 0.0005        # allowed constraint violation of the dual stop test
  # String stability (not in the thesis, whose full-scale fleets leave both out):
  headway_s: 0.1           # a follower keeps d_safe + headway_s * v (constant time gap, Ploeg et al.)
  follow_margin_mps: 0.1   # a follower's set-point: min(v_follow, its own speed + margin)
  fallback_v_mps: 0.65     # the followers' AUTOTRAC fallback speed at d_safe (their own value, not v_lead)

# Thesis start: leader at 0, follower i at -(13 + 15 (i-2)) m full scale, everyone at its set-point.
start_gaps_m: [0.65, 0.75, 0.75, 0.75, 0.75, 0.75, 0.75, 0.75, 0.75] # gap i: robot i-1 to robot i (m)
start_speeds_mps: [0.65, 0.78625, 0.78625, 0.78625, 0.78625, 0.78625, 0.78625, 0.78625, 0.78625, 0.78625] # m/s, leader first
