# Test-time adaptation (thesis §5.3.5, Fig. 5.14): CC-DISC with per-cell online updates during
# evaluation (eta 0.01, reset per pole length) against static CC-DISC, on the same 25 agents as
# cartpole-dqn.yaml, with ccalib's TD target and with the thesis code's (truncation as terminal).
# The static methods' jobs are reused from cartpole-dqn and cartpole-dqn-reference-target.
name: thesis-cartpole-dqn-adaptive
env: CartPole-v1
physics: consistent
agents: {algos: [dqn], seeds: 25, preset: thesis, nominal_episodes: 100}   # threshold 490 (B.3)
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
    - {name: cc-disc, label: cc-disc-tta, adaptive: true,
       alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
    - {name: cc-disc, label: cc-disc-tat, truncation_as_terminal: true,
       alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
    - {name: cc-disc, label: cc-disc-tat-tta, truncation_as_terminal: true, adaptive: true,
       alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
evaluation: {episodes: 250, shift: {param: length, values: thesis}}   # r_min 0 (B.3)
report: {reps: 50000, level: 0.95, seed: 0}
