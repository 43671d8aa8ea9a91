# Thesis protocol, LunarLander: gravity -12 .. -0.5 (24 values); CC-NN (the thesis ran it with
# 120k training steps), and CC-DISC as 4 bins with 4 tilings (the 6-bin grid has 6.7 M cells).
name: thesis-lunarlander-dqn
env: LunarLander-v3
agents: {algos: [dqn], seeds: 25, preset: thesis, overrides: {total_timesteps: 120000},
         nominal_episodes: 100}   # threshold 200
calibration:
  transitions: 10000
  methods:
    - {name: cc-nn, alpha: 0.1, k: 50, max_distance_quantile: 0.9}
    - {name: cc-disc, alpha: 0.01, bins: 4, discretiser: tile, options: {n_tilings: 4},
       quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
evaluation: {episodes: 250, shift: {param: gravity, values: thesis}}   # r_min 0
report: {reps: 50000, level: 0.95, seed: 0}
