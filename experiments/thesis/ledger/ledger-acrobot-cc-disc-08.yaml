# ledger step 8 of Acrobot-v1 cc-disc: restores truncation as terminal
name: ledger-acrobot-cc-disc-08
env: Acrobot-v1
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
    options:
      grid_bounds: episodes
      fallback_floor_zero: true
      drop_last_transition: true
evaluation:
  episodes: 250
  shift:
    param: LINK_LENGTH_1
    values: thesis
report:
  reps: 50000
  level: 0.95
  seed: 0
