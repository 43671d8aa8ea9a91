# Confirmation on fresh agents (results/confirm/PREREGISTRATION.md, claim C6): the CC-DISC
# method and protocol of thesis-mountaincar-dqn on seeds 25-49.
name: confirm-mountaincar
env: MountainCar-v0
agents: {algos: [dqn], seeds: [25, 26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49], preset: thesis, nominal_episodes: 100}   # threshold -110
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.05, bins: 10, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
evaluation: {episodes: 250, shift: {param: gravity, values: thesis}}   # r_min -200
report: {reps: 50000, level: 0.95, seed: 0}
