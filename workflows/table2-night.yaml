# Table 2 at the paper's scale that fits in one night (12 h) on a 2-core machine: everything as
# in table2.yaml (1M transitions, 7 members / 30 dropout passes, 400 x 1000 AWR updates per
# policy) but 2 seeds instead of the paper's 3, so 14 policies instead of 21.
#
# `python benchmarks/estimate_table2.py --workflow workflows/table2-night.yaml` measures it
# here: about 11.1 h on an idle 2-core machine (table2.yaml: about 17.7 h). The other way to
# fit is 3 seeds at 0.68x the RL budget (rl.updates 270000); the policies are 99% of the work.
name: table2-night
description: Table 2 of the OPAL paper at paper scale with 2 seeds, sized for one night on 2 cores
tasks: [maze2d-umaze]
methods: [random, ensemble-disagreement, ensemble-infogain, dropout-disagreement, dropout-infogain]
baselines: [gt, zero]
algorithms: [awr]
seeds: [0, 1]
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
