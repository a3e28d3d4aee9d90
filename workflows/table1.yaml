# The paper's Table 1: is a learned reward needed at all? Offline RL (AWR, as in the paper's
# Table 1) on the ground-truth reward vs a constant (the dataset's mean) vs zero, against the
# random policy, for every task generated here, 3 seeds, under the authors' protocol
# (`protocol: paper`, docs/protocol.md), whose per-task preset sets the AWR iterations: 400 on
# the mazes and hopper, 1000 on HalfCheetah and Walker2d (appendix; config/protocols.py). The
# sweep prints the degradation % = max(GT - max(Avg, Zero, Random), 0) / |GT| x 100 per task and
# flags tasks above 25% as suited to reward learning. The appendix's extended tables (BCQ, BEAR,
# CQL) are workflows/table1-extended.yaml.
name: table1
description: Reward-sensitivity audit (GT vs avg vs zero reward) of every generated task, AWR, authors' protocol
protocol: paper
tasks: [maze2d-umaze, maze2d-medium, halfcheetah-random, hopper-random,
        # D4RL-style levels (issue 22) whose SAC behaviour policy is shipped
        # (docs/behaviour/README.md)
        hopper-medium, hopper-medium-replay, hopper-medium-expert, hopper-expert,
        halfcheetah-medium, halfcheetah-medium-replay, halfcheetah-medium-expert, halfcheetah-expert,
        walker2d-medium-replay]
methods: []
baselines: [gt, avg, zero]
algorithms: [awr]
seeds: [0, 1, 2]
evaluation:
  episodes: 50
