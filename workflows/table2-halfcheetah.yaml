# Table 2 of the OPAL paper, the HalfCheetah row, at the paper's protocol and scale: D4RL's
# halfcheetah-random (1M transitions of a uniform random policy on HalfCheetah-v5, D4RL's recipe),
# 15 rounds of 10 queries after 50 initial pairs (section 5), AWR 1000 iterations of 500 critic +
# 1000 actor steps on the authors' 50,000-transition buffer (appendix: 1000 iterations on the
# higher-dimensional tasks), 3 seeds as the paper's tables, 50 evaluation episodes. `avg` and
# `zero` make it Table 1's halfcheetah-random row too, and the reward stage's held-out accuracy
# its Table 3 row.
#
# A HalfCheetah policy costs 2.5x a hopper one (1000 iterations against 400), so the 24 policies
# run as three parts, one serial sweep per core, each part's policies one stacked group
# (rl.group_size unset):
#   opal-pipe sweep workflows/table2-halfcheetah.yaml --executor serial \
#     --set 'methods=[random,ensemble-disagreement]' --set 'baselines=[gt]'
#   opal-pipe sweep workflows/table2-halfcheetah.yaml --executor serial \
#     --set 'methods=[ensemble-infogain,dropout-disagreement,dropout-infogain]'
#   opal-pipe sweep workflows/table2-halfcheetah.yaml --executor serial \
#     --set 'methods=[]' --set 'baselines=[avg,zero]'
# A part with methods always holds the GT policies (its normalisers): the first two parts share
# them on one store, whichever reaches its policy phase first trains them and the other waits
# for them (orchestration/groups.py). About 1.8, 1.8 and 1.2 h of one core on the Intel Xeon
# model 167, after the reward models; more than a session on model 85 (docs/results/plan.csv).
# `--until reward` runs the reward models alone: Table 3. docs/results/index.md says which parts
# are done.
name: table2-halfcheetah
description: Table 2 (and Tables 1 and 3) of the OPAL paper, halfcheetah-random, authors' protocol and scale, 3 seeds
protocol: paper
tasks: [halfcheetah-random]
methods: [random, ensemble-disagreement, ensemble-infogain, dropout-disagreement, dropout-infogain]
baselines: [gt, zero, avg]
algorithms: [awr]
seeds: [0, 1, 2]
queries:
  heldout_pairs: 500
rl:
  updates: 1000         # AWR iterations (each 500 critic + 1000 actor steps)
evaluation:
  episodes: 50
