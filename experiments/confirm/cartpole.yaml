# Confirmation on fresh agents (results/confirm/PREREGISTRATION.md, claims C1-C3): the
# methods and protocol of beyond-cartpole / thesis-cartpole-dqn on seeds 25-49, trained here
# for the first time.
name: confirm-cartpole
env: CartPole-v1
physics: consistent
agents: {algos: [dqn], seeds: [25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49], preset: thesis, nominal_episodes: 100}   # threshold 490 (B.3)
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
    - {name: cc-disc, label: cc-disc-auto, options: {fallback: auto},
       alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
    - {name: cc-disc, label: cc-disc-tta, adaptive: true,
       alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
evaluation: {episodes: 250, shift: {param: length, values: thesis}}   # r_min 0 (B.3)
report: {reps: 50000, level: 0.95, seed: 0}
