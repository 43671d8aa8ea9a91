# Confirmation on fresh agents (results/confirm/PREREGISTRATION.md, claim C4): ledger step 0
# of CartPole CC-DISC (the full reference protocol) on seeds 25-49.
name: confirm-cartpole-reference
env: CartPole-v1
agents:
  algos:
  - dqn
  seeds: [25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49]
  preset: thesis
  nominal_episodes: 100
  seed_filter: any_policy
calibration:
  transitions: 10000
  methods:
  - name: cc-disc
    alpha: 0.01
    bins: 6
    quantiles:
    - 0.1
    - 0.9
    min_calib: 50
    max_calib: 500
    quantile: reference
    truncation_as_terminal: true
    options:
      grid_bounds: episodes
      fallback_floor_zero: true
      drop_last_transition: true
  - name: cc-nn
    alpha: 0.1
    k: 50
    max_distance_quantile: 0.9
    quantile: reference
    truncation_as_terminal: true
    action_as_feature: true
    options:
      winsorise: 0.01
      fallback: max_score
evaluation:
  episodes: 250
  shift:
    param: length
    values: thesis
  below_r_min: keep
  pairing: unpaired
report:
  reps: 50000
  level: 0.95
  seed: 0
  thesis_interval: true
physics: reference
