# Thesis protocol, MountainCar: gravity 0.001 .. 0.005 (17 values), 10 bins per dim,
# alpha 0.05 for CC-DISC as in the thesis code.
name: thesis-mountaincar-dqn
env: MountainCar-v0
agents: {algos: [dqn], seeds: 25, preset: thesis, nominal_episodes: 100}   # threshold -110
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.05, bins: 10, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
    - {name: cc-nn, alpha: 0.1, k: 50, max_distance_quantile: 0.9}
evaluation: {episodes: 250, shift: {param: gravity, values: thesis}}   # r_min -200
report: {reps: 50000, level: 0.95, seed: 0}
