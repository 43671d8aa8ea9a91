# ledger step 0 of LunarLander-v3 cc-nn: the full reference protocol
name: ledger-lunarlander-k50-cc-nn-00
env: LunarLander-v3
agents:
  algos:
  - dqn
  seeds: 25
  preset: thesis
  overrides:
    total_timesteps: 120000
  nominal_episodes: 100
  seed_filter: any_policy
calibration:
  transitions: 10000
  methods:
  - name: cc-nn
    alpha: 0.1
    k: 50
    max_distance_quantile: 0.99
    quantile: reference
    truncation_as_terminal: true
    action_as_feature: true
    options:
      winsorise: 0.01
      fallback: max_score
evaluation:
  episodes: 100
  shift:
    param: gravity
    values: thesis
  below_r_min: keep
  pairing: unpaired
report:
  reps: 50000
  level: 0.95
  seed: 0
  thesis_interval: true
