# State-space discretisers for CC-DISC (thesis §5.3.1, Fig. 5.10): uniform grid, tile coding
# (4 offset grids) and a data-driven binary partition, each at 4 and 6 bins per dimension.
# Run after the experiment: ccalib run experiments/thesis/cartpole-dqn.yaml
name: cartpole-discretisers
experiment: thesis-cartpole-dqn
method: cc-disc
base:
  alpha: 0.01
  quantiles: [0.1, 0.9]
  min_calib: 50
  max_calib: 500
  options: {n_tilings: 4, max_depth: 6, min_samples_leaf: 50}   # tile / tree settings
search:
  discretiser: {grid: [grid, tile, tree]}
  bins: {grid: [4, 6]}
metric: headline
mode: max
max_concurrent_trials: 2
