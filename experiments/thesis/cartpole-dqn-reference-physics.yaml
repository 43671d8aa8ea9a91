# Only the thesis code's physics (setattr of `length`, polemass_length left at nominal); every
# other semantics is ccalib's default. Isolates the physics from the quantile and TD-target fixes.
name: thesis-cartpole-dqn-reference-physics
env: CartPole-v1
physics: reference
agents: {algos: [dqn], seeds: 25, preset: thesis, nominal_episodes: 100}
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
evaluation: {episodes: 250, shift: {param: length, values: thesis}}
report: {reps: 50000, level: 0.95, seed: 0}
