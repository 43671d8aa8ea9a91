# Effect of the miscoverage rate alpha on CC-DISC (thesis §5.3.4, Fig. 5.13): the thesis finds
# the headline flat around 1.1-1.2 except a peak of 1.64 at alpha = 0.01.
# Run after the experiment: ccalib run experiments/thesis/cartpole-dqn.yaml
name: cartpole-alpha
experiment: thesis-cartpole-dqn
method: cc-disc
base: {bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}   # thesis Table B.2
search:
  alpha: {grid: [0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3]}
metric: headline      # mean over the 15 pole lengths of the per-length IQM ratio over seeds
mode: max
max_concurrent_trials: 2
