# Thesis reference platoon (Privacy-preserving MPC, TU Delft 2020, chapter 5), full scale:
# road-vehicle lengths (m) and speeds (m/s). For replicating the thesis's numbers (QP,
# iteration counts); the speeds are far above a ROSbot's cap, so do not drive robots with it.
kind: fleet
name: platoon2-full
scale: full
robot: ../robots/rosbot2.yaml      # relative to this file's folder
robots: [r1, r2]                   # leader first

controller:
  horizon: 10          # N steps
  dt_s: 0.1            # step t (s)
  q_lead: 15           # leader speed weight
  q_follow: 11         # follower speed weight
  r: 1                 # input (acceleration) weight
  v_lead: 13.0         # leader speed set-point (m/s)
  v_follow: 15.725     # follower speed set-point (m/s)
  v_platoon: 14.0      # leader speed cap (m/s)
  d_safe_m: 10.0       # minimum gap p_(i-1) - p_i (m)
  delta: 0.01          # allowed constraint violation of the dual stop test

# Thesis start: leader at 0, follower i at -(13 + 15 (i-2)) m full scale, everyone at its set-point.
start_gaps_m: [13.0]               # gap i: robot i-1 to robot i (m)
start_speeds_mps: [13.0, 15.725]   # m/s, leader first
