# Thesis §5.2.6 / Fig. 5.9: coverage of CC-DISC (uniform grid) at alpha = 0.1 with every cell's
# calibration set fixed to 250 scores (min_calib = max_calib = 250), after a long observation
# stage so that most visited cells fill up. The thesis observed 10 M transitions over 15 seeds;
# here 1 M transitions per kept seed (the same thesis-cartpole-dqn agents), with coverage
# measured on a fresh 1 M nominal transitions. Both semantics: ccalib's and the thesis code's.
name: thesis-cartpole-coverage
env: CartPole-v1
physics: consistent
agents: {algos: [dqn], seeds: 25, preset: thesis, nominal_episodes: 100}   # threshold 490 (B.3)
calibration:
  transitions: 1000000
  methods:
    - {name: cc-disc, label: cc-disc-n250, alpha: 0.1, bins: 6, quantiles: [0.1, 0.9],
       min_calib: 250, max_calib: 250}
    - {name: cc-disc, label: cc-disc-n250-thesis-code, alpha: 0.1, bins: 6, quantiles: [0.1, 0.9],
       min_calib: 250, max_calib: 250, quantile: reference, truncation_as_terminal: true}
evaluation: {episodes: 250, shift: {param: length, values: thesis}}   # r_min 0 (B.3)
report: {reps: 50000, level: 0.95, seed: 0}
