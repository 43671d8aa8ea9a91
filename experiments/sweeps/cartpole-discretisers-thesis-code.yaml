# The same ablation as cartpole-discretisers.yaml with the thesis code's semantics (reference
# physics, numpy "higher" quantile, time-limit truncation as terminal), on the agents of
# thesis-cartpole-dqn-reference: the setting the thesis's published numbers come from.
name: cartpole-discretisers-thesis-code
experiment: thesis-cartpole-dqn-reference
method: cc-disc
base:
  alpha: 0.01
  quantiles: [0.1, 0.9]
  min_calib: 50
  max_calib: 500
  quantile: reference
  truncation_as_terminal: true
  options: {n_tilings: 4, max_depth: 6, min_samples_leaf: 50}   # tile / tree settings
search:
  discretiser: {grid: [grid, tile, tree]}
  bins: {grid: [4, 6]}
metric: headline
mode: max
max_concurrent_trials: 2
