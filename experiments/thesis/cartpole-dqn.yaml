# Thesis protocol, CartPole (thesis §5.1, Tables B.1-B.3): 25 DQN seeds, CC-DISC and CC-NN,
# 250 paired episodes at each of the 15 thesis pole lengths.
name: thesis-cartpole-dqn
env: CartPole-v1
physics: consistent
agents: {algos: [dqn], seeds: 25, preset: thesis, nominal_episodes: 100}   # threshold 490 (B.3)
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
    - {name: cc-nn, alpha: 0.1, k: 50, max_distance_quantile: 0.9}
evaluation: {episodes: 250, shift: {param: length, values: thesis}}   # r_min 0 (B.3)
report: {reps: 50000, level: 0.95, seed: 0}
