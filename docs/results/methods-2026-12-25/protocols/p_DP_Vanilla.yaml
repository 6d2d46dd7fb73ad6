name: methods-2026-12-25
seed: 100
max_duration: 40.0
planner_latency: 0.1
in_distribution:
  shapes:
  - square
  - circle
  - octagon
  trials_per_shape: 7
zero_shot:
  shapes:
  - hexagon
  - triangle
  trials_per_shape: 10
  entry_trials: {}
methods:
  DP-Vanilla: docs/results/methods-2026-12-25/checkpoints/dp
zero_shot_entries:
- DP-Vanilla
reference_times:
  square: 18.4
  circle: 15.4
  octagon: 15.0
  hexagon: 16.0
  triangle: 16.0
