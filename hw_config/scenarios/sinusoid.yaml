# Sinusoidal leader speed (Plexe's "sinusoidal" scenario): set-point
#   v(t) = speed_mps + amplitude_mps * sin(2 pi t / period_s)
# ROBOT scale: speeds m/s, times s. 0.65 +- 0.1 m/s at 0.2 Hz (Plexe: ~0.2 Hz),
# peaking above v_platoon (0.7 m/s) so the leader's speed cap becomes active.
kind: scenario
name: sinusoid
duration_s: 60
seed: 0
leader:
  kind: sinusoid
  speed_mps: 0.65        # mean set-point (m/s)
  amplitude_mps: 0.1     # (m/s)
  period_s: 5.0          # (s)
