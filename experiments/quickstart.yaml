# A few-minute CartPole experiment: 3 DQN seeds, CC-DISC, a small pole-length grid.
name: quickstart-cartpole
env: CartPole-v1
physics: consistent
agents:
  algos: [dqn]
  seeds: 3
  preset: thesis
  overrides: {total_timesteps: 20000}
  threshold: 100          # a short training budget: keep seeds that learned something
  nominal_episodes: 20
calibration:
  transitions: 10000
  methods:
    - {name: cc-disc, alpha: 0.01, bins: 6, quantiles: [0.1, 0.9], min_calib: 50, max_calib: 500}
evaluation:
  episodes: 50
  shift: {param: length, values: [0.5, 1.0, 1.5, 2.0, 2.5]}
  r_min: 0
report: {reps: 50000, level: 0.95, seed: 0}
