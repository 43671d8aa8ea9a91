# The thesis code's semantics, to isolate what each fix changes: setattr-only physics (pole
# length without polemass_length), numpy "higher" quantile, truncation treated as terminal.
name: thesis-cartpole-dqn-reference
env: CartPole-v1
physics: reference
agents: {algos: [dqn], seeds: 25, preset: thesis, nominal_episodes: 100}
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500,
       quantile: reference, truncation_as_terminal: true}
    - {name: cc-nn, alpha: 0.1, k: 50, max_distance_quantile: 0.9, quantile: reference,
       truncation_as_terminal: true, action_as_feature: true}
evaluation: {episodes: 250, shift: {param: length, values: thesis}}
report: {reps: 50000, level: 0.95, seed: 0}
