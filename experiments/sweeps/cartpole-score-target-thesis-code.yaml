# The same ablation as cartpole-score-target.yaml with the thesis code's semantics (reference
# physics, numpy "higher" quantile, time-limit truncation as terminal), on the agents of
# thesis-cartpole-dqn-reference: the setting the thesis's published numbers come from.
name: cartpole-score-target-thesis-code
experiment: thesis-cartpole-dqn-reference
method: cc-disc
base: {alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500,
       quantile: reference, truncation_as_terminal: true}
search:
  score: {grid: [signed, unsigned]}
  target: {grid: [td, mc]}
metric: headline
mode: max
max_concurrent_trials: 2
