# ledger step 2 of MountainCar-v0 cc-disc: restores seed filter
name: ledger-mountaincar-cc-disc-02
env: MountainCar-v0
agents:
  algos:
  - dqn
  seeds: 25
  preset: thesis
  nominal_episodes: 100
  threshold: -200.0
calibration:
  transitions: 10000
  methods:
  - name: cc-disc
    alpha: 0.05
    bins: 10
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
    param: gravity
    values: thesis
  r_min: -210.0
  below_r_min: keep
  pairing: unpaired
report:
  reps: 50000
  level: 0.95
  seed: 0
