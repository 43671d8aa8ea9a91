# The run behind the published LunarLander CC-NN figure (thesis Fig. 5.6): the settings of
# foty-hub/msc_thesis@9374447:notebooks/cartpole/test_kernel_idea.py (alpha 0.1 #L27, 10,000
# transitions #L31, 120,000 training steps #L32, distance cut-off quantile 0.99 #L235,
# 100 episodes #L194), which differ from Table B.2. k is 25 in every committed version of the
# script, but its output folder is named k50: both are run (k50 here). Its score winsorising
# (#L226-L229, #L264) is a thesis-code choice of protocol: reference, not set here.
name: thesis-lunarlander-ccnn-kernel-k50
env: LunarLander-v3
agents: {algos: [dqn], seeds: 25, preset: thesis, overrides: {total_timesteps: 120000},
         nominal_episodes: 100}   # threshold 200
calibration:
  transitions: 10000
  methods:
    - {name: cc-nn, alpha: 0.1, k: 50, max_distance_quantile: 0.99}
evaluation: {episodes: 100, shift: {param: gravity, values: thesis}}   # r_min 0
report: {reps: 50000, level: 0.95, seed: 0}
