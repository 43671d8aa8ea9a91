# The thesis code's semantics on LunarLander (see cartpole-dqn-reference.yaml).
name: thesis-lunarlander-dqn-reference
env: LunarLander-v3
physics: reference
agents: {algos: [dqn], seeds: 25, preset: thesis, overrides: {total_timesteps: 120000},
         nominal_episodes: 100}   # threshold 200
calibration:
  transitions: 10000
  methods:
    - {name: cc-nn, alpha: 0.1, k: 50, max_distance_quantile: 0.9, quantile: reference,
       truncation_as_terminal: true, action_as_feature: true}
    - {name: cc-disc, alpha: 0.01, bins: 4, discretiser: tile, options: {n_tilings: 4},
       quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500, quantile: reference,
       truncation_as_terminal: true}
evaluation: {episodes: 250, shift: {param: gravity, values: thesis}}   # r_min 0
report: {reps: 50000, level: 0.95, seed: 0}
