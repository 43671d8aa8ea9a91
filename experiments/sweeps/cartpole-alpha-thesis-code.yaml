# The same ablation as cartpole-alpha.yaml with the thesis code's semantics (reference
# physics, numpy "higher" quantile, time-limit truncation as terminal), on the agents of
# thesis-cartpole-dqn-reference: the setting the thesis's published numbers come from.
name: cartpole-alpha-thesis-code
experiment: thesis-cartpole-dqn-reference
method: cc-disc
base: {bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500,
       quantile: reference, truncation_as_terminal: true}   # thesis Table B.2
search:
  alpha: {grid: [0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3]}
metric: headline      # mean over the 15 pole lengths of the per-length IQM ratio over seeds
mode: max
max_concurrent_trials: 2
