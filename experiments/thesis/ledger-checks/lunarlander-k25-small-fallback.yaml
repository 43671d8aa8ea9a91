# A check on the LunarLander ledger (k 25), not a ledger step: its step 8 (unclipped scores)
# changes both the per-point offsets and the fallback (the largest score: 1.3 - 3.6 winsorised,
# 29 - 195 unclipped). This runs step 9's settings (ccalib's defaults: unclipped scores, the
# fallback = the largest calibrated offset, 13 - 64) beside the same calibrators with a fixed
# small fallback of 2 return units, about the winsorised one. Same agents, calibration
# transitions and paired episodes (content keys: cc-nn's jobs are step 9's).
name: ledger-check-lunarlander-k25-small-fallback
env: LunarLander-v3
agents: {algos: [dqn], seeds: 25, preset: thesis, overrides: {total_timesteps: 120000},
         nominal_episodes: 100}
calibration:
  transitions: 10000
  methods:
    - {name: cc-nn, alpha: 0.1, k: 25, max_distance_quantile: 0.99}
    - {name: cc-nn, label: cc-nn-fallback-2, options: {fallback: 2.0},
       alpha: 0.1, k: 25, max_distance_quantile: 0.99}
evaluation: {episodes: 100, shift: {param: gravity, values: thesis}}
report: {reps: 50000, level: 0.95, seed: 0}
