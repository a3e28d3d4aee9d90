# A seconds-long Table 1 for the tests: GT vs avg vs zero vs random, two algorithms.
name: tiny-table1
tasks: [maze2d-umaze]
methods: []
baselines: [gt, avg, zero]
algorithms: [awr, bc]
seeds: [0]
dataset:
  steps: 3000
rl:
  updates: 50
  batch_size: 32
  log_every: 25
evaluation:
  episodes: 2
  max_steps: 20
