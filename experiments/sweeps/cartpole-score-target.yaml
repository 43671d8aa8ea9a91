# Nonconformity score and target for CC-DISC (thesis §5.3.2-5.3.3, Figs. 5.11 and 5.12):
# signed vs unsigned score (thesis: 1.60 vs 1.39) and TD vs Monte Carlo target (1.64 vs 1.67).
# Run after the experiment: ccalib run experiments/thesis/cartpole-dqn.yaml
name: cartpole-score-target
experiment: thesis-cartpole-dqn
method: cc-disc
base: {alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
search:
  score: {grid: [signed, unsigned]}
  target: {grid: [td, mc]}
metric: headline
mode: max
max_concurrent_trials: 2
