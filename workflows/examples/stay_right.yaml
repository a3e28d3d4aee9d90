# Your own preference without touching the package: the supervisor is a function in
# my_prefs.py next to this file. Run: opal-pipe sweep workflows/examples/stay_right.yaml
name: stay-right
tasks: [maze2d-umaze]          # the data and the evaluation env
methods: [ensemble-disagreement]
seeds: [0]
dataset:
  steps: 100000
  supervisor: my_prefs:stay_right
rl:
  updates: 10000
