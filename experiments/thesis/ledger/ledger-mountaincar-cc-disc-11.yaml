# ledger step 11 of MountainCar-v0 cc-disc: restores last transition dropped
name: ledger-mountaincar-cc-disc-11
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
  - name: cc-disc
    alpha: 0.05
    bins: 10
    quantiles:
    - 0.1
    - 0.9
    min_calib: 50
    max_calib: 500
evaluation:
  episodes: 250
  shift:
    param: gravity
    values: thesis
report:
  reps: 50000
  level: 0.95
  seed: 0
