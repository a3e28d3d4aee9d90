# Table 2 of the OPAL paper, the hopper row, at the paper's protocol and scale. The paper does not
# say which hopper dataset it used; this is hopper-random (1M transitions of a uniform random
# policy on Hopper-v5, D4RL's recipe). 15 rounds of 10 queries after 50 initial pairs (section 5),
# AWR 400 iterations on the authors' 50,000-transition buffer, 5 seeds, 50 evaluation episodes.
# `avg` makes it Table 1's hopper-random row too. Run as parts like workflows/table2-umaze.yaml:
#   opal-pipe sweep workflows/table2-hopper.yaml --executor serial \
#     --set 'methods=[random,ensemble-disagreement,ensemble-infogain]' --set 'baselines=[gt]'
#   opal-pipe sweep workflows/table2-hopper.yaml --executor serial \
#     --set 'methods=[dropout-disagreement,dropout-infogain]' --set 'baselines=[zero,avg]'
# or, for Tables 1 and 3 alone: `--set 'methods=[]'` (gt, zero, avg policies) and `--until reward`
# (the 25 reward models and their held-out accuracy).
name: table2-hopper
description: Table 2 (and Tables 1 and 3) of the OPAL paper, hopper-random, authors' protocol and scale, 5 seeds
protocol: paper
tasks: [hopper-random]
methods: [random, ensemble-disagreement, ensemble-infogain, dropout-disagreement, dropout-infogain]
baselines: [gt, zero, avg]
algorithms: [awr]
seeds: [0, 1, 2, 3, 4]
queries:
  heldout_pairs: 500
rl:
  updates: 400          # AWR iterations (each 500 critic + 1000 actor steps)
evaluation:
  episodes: 50
