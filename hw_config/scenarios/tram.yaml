# AUTOTRAC 2020 highway test (J-shaped single-lane track, 3 minutes, a "tram"
# obstacle crossing the lane): piecewise-constant leader set-point.
# ROBOT scale: speeds m/s, times s. Segment i holds speed_mps from the previous
# until_s (0 for the first) up to its own until_s; the last segment must reach duration_s.
kind: scenario
name: tram
duration_s: 180
seed: 0
leader:
  kind: tram
  segments:
    - {until_s: 60,  speed_mps: 0.65}   # cruise on the straight
    - {until_s: 80,  speed_mps: 0.35}   # slow section: the J's curve
    - {until_s: 95,  speed_mps: 0.0}    # wait: the tram crosses the lane
    - {until_s: 120, speed_mps: 0.35}   # pull away through the crossing
    - {until_s: 180, speed_mps: 0.65}   # cruise to the end
