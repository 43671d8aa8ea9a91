# ledger step 7 of LunarLander-v3 cc-nn: restores action as feature
name: ledger-lunarlander-k25-cc-nn-07
env: LunarLander-v3
agents:
  algos:
  - dqn
  seeds: 25
  preset: thesis
  overrides:
    total_timesteps: 120000
  nominal_episodes: 100
calibration:
  transitions: 10000
  methods:
  - name: cc-nn
    alpha: 0.1
    k: 25
    max_distance_quantile: 0.99
    options:
      winsorise: 0.01
      fallback: max_score
evaluation:
  episodes: 100
  shift:
    param: gravity
    values: thesis
report:
  reps: 50000
  level: 0.95
  seed: 0
