# ledger step 4 of MountainCar-v0 cc-nn: restores r_min
name: ledger-mountaincar-cc-nn-04
env: MountainCar-v0
agents:
  algos:
  - dqn
  seeds: 25
  preset: thesis
  nominal_episodes: 100
calibration:
  transitions: 10000
  methods:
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
    param: gravity
    values: thesis
  below_r_min: keep
  pairing: unpaired
report:
  reps: 50000
  level: 0.95
  seed: 0
