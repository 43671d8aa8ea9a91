# ledger step 5 of CartPole-v1 cc-disc: restores physics
name: ledger-cartpole-cc-disc-05
env: CartPole-v1
agents:
  algos:
  - dqn
  seeds: 25
  preset: thesis
  nominal_episodes: 100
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
evaluation:
  episodes: 250
  shift:
    param: length
    values: thesis
report:
  reps: 50000
  level: 0.95
  seed: 0
