# One thesis-code semantics at a time on consistent physics: `cc-disc` with a time-limit
# truncation treated as terminal (y = r), `cc-disc-ref-quantile` with the numpy "higher" quantile.
name: thesis-cartpole-dqn-reference-target
env: CartPole-v1
physics: consistent
agents: {algos: [dqn], seeds: 25, preset: thesis, nominal_episodes: 100}
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500,
       truncation_as_terminal: true}
    - {name: cc-disc, label: cc-disc-ref-quantile, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9],
       min_calib: 50, max_calib: 500, quantile: reference}
evaluation: {episodes: 250, shift: {param: length, values: thesis}}
report: {reps: 50000, level: 0.95, seed: 0}
