# Confirmation on fresh agents (results/confirm/PREREGISTRATION.md, claim C7): the method and
# protocol of beyond-lunarlander-embedding on seeds 25-49 (the agents of confirm-lunarlander).
name: confirm-lunarlander-embedding
env: LunarLander-v3
agents: {algos: [dqn], seeds: [25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49], preset: thesis, overrides: {total_timesteps: 120000},
         nominal_episodes: 100}   # threshold 200
calibration:
  transitions: 10000
  methods:
    - {name: cc-nn, label: cc-nn-embedding-auto,
       options: {features: embedding, fallback: auto, fallback_episodes: 20},
       alpha: 0.1, k: 50, max_distance_quantile: 0.9}
evaluation: {episodes: 20, shift: {param: gravity, values: thesis}}   # r_min 0
report: {reps: 50000, level: 0.95, seed: 0}
