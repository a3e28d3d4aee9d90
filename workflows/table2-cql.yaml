# Table 2 of the OPAL paper with CQL (its appendix table), the two mazes: the reward models of
# Table 2's AWR rows (the same datasets, pools, rounds and seeds), CQL on the relabelled
# transitions, GT as the normaliser, 50 evaluation episodes. NOT RUN: see below.
#
# The paper gives no CQL update count; the CQL authors run 1M. The convergence check
# (docs/results/index.md, "Convergence check (CQL, ...)") finds GT-reward CQL on both mazes
# still moving at 40k-80k updates (umaze: 90.5 raw at 40k, 110.4 at 80k; medium: 124.2 at 40k,
# 68.8 at 60k), and at about 8.5
# updates/s of a CPU core (AMD EPYC family 26 model 2) this workflow's 36 policies at 80k
# updates are about 94 h of a core (plan.csv). So it is here for a machine with a GPU
# (rl.device: auto trains there): extend the check first, e.g.
#   opal-pipe sweep workflows/table1-extended.yaml --set 'tasks=[maze2d-medium]' \
#     --set 'algorithms=[cql]' --set 'baselines=[gt]' --set 'seeds=[0]' --set rl.updates=200000
# (each longer run goes on from the shorter run's end checkpoint), then set rl.updates to the
# count it has settled by and run the cells in parts, GT first:
#   opal-pipe sweep workflows/table2-cql.yaml --set 'tasks=[maze2d-umaze]' --set 'methods=[]'
#   opal-pipe sweep workflows/table2-cql.yaml --set 'tasks=[maze2d-umaze]' --set 'methods=[random]' --set 'baselines=[]'
# CQL trains on all transitions (the CQL authors' code has no 50k buffer), so the run is tagged
# opal.protocol.overrides=rl.replay_buffer. A part stopped midway (timeout 110m ...) goes on
# from its last checkpoint when run again on the same store (README, "Long policies").
name: table2-cql
description: Table 2 of the OPAL paper with CQL (appendix), the mazes, 3 seeds (not run on this CPU; see the header)
protocol: paper
tasks: [maze2d-umaze, maze2d-medium]
methods: [random, ensemble-disagreement, ensemble-infogain, dropout-disagreement, dropout-infogain]
baselines: [gt]
algorithms: [cql]
seeds: [0, 1, 2]
queries:
  heldout_pairs: 500
rl:
  updates: 100000       # CQL gradient updates: a tenth of the CQL authors'; not yet shown converged (see above)
  replay_buffer: null
evaluation:
  episodes: 50
overrides:
  maze2d-umaze:
    reward:
      rounds: 5
  maze2d-medium:
    reward:
      rounds: 10
