# Thesis Fig. 5.8: DQN, Double DQN and CQL-DQN on Acrobot, each with and without CC-DISC.
# The DQN agents are those of thesis-acrobot-dqn; the 50 new agents cost ≈ 6.7 CPU-min each.
name: thesis-acrobot-baselines
env: Acrobot-v1
agents: {algos: [dqn, ddqn, cql], seeds: 25, preset: thesis, nominal_episodes: 100}   # threshold -100
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
evaluation: {episodes: 250, shift: {param: LINK_LENGTH_1, values: thesis}}   # r_min -200
report: {reps: 50000, level: 0.95, seed: 0}
