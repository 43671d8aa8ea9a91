# Thesis protocol, Acrobot: LINK_LENGTH_1 0.5 .. 2.0 (16 values), 6 bins per dim.
name: thesis-acrobot-dqn
env: Acrobot-v1
agents: {algos: [dqn], seeds: 25, preset: thesis, nominal_episodes: 100}   # threshold -100
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
    - {name: cc-nn, alpha: 0.1, k: 50, max_distance_quantile: 0.9}
    # test-time adaptation (thesis §5.3.5, Fig. 5.14: tested on CartPole and Acrobot)
    - {name: cc-disc, label: cc-disc-tta, adaptive: true,
       alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
evaluation: {episodes: 250, shift: {param: LINK_LENGTH_1, values: thesis}}   # r_min -200
report: {reps: 50000, level: 0.95, seed: 0}
