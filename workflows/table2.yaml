# The paper's Table 2 (OPAL with AWR, reward after N rounds of querying) at the paper's scale,
# for the tasks that can be generated here. Rows for more tasks are added as they land.
#
# Paper settings: 1M transitions; 7-member ensembles or 30 dropout passes; reward MLP
# [512, 256, 128, 64, 32]; 50-step snippets; 5 initial pairs and 1 query per round on the
# mazes; N = 5 rounds for maze2d-umaze; AWR 400 iterations on the mazes (read here as 400 x
# 1000 updates of batch 256); 3 seeds. Normalized: offline RL on the ground-truth reward =
# 100, random policy = 0.
name: table2
description: Table 2 of the OPAL paper at paper scale (AWR, all five query methods, 3 seeds)
tasks: [maze2d-umaze]
methods: [random, ensemble-disagreement, ensemble-infogain, dropout-disagreement, dropout-infogain]
baselines: [gt, zero]
algorithms: [awr]
seeds: [0, 1, 2]
dataset:
  steps: 1000000
queries:
  snippet_length: 50
  pool_snippets: 2000
  pool_pairs: 10000
  heldout_pairs: 500
reward:
  ensemble_size: 7
  dropout_passes: 30
  rounds: 10
rl:
  updates: 400000
  batch_size: 256
evaluation:
  episodes: 50
overrides:
  maze2d-umaze:
    reward:
      rounds: 5
