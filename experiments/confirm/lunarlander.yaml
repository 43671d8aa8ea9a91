# Confirmation on fresh agents (results/confirm/PREREGISTRATION.md, claims C8, C9): the
# methods and protocol of beyond-lunarlander on seeds 25-49.
name: confirm-lunarlander
env: LunarLander-v3
agents: {algos: [dqn], seeds: [25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49], preset: thesis, overrides: {total_timesteps: 120000},
         nominal_episodes: 100}   # threshold 200
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, label: cc-disc-global, discretiser: tile, options: {n_tilings: 4, fallback: global},
       alpha: 0.01, bins: 4, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
    - {name: cc-nn, label: cc-nn-auto, options: {fallback: auto}, alpha: 0.1, k: 50, max_distance_quantile: 0.9}
evaluation: {episodes: 100, shift: {param: gravity, values: thesis}}   # r_min 0
report: {reps: 50000, level: 0.95, seed: 0}
