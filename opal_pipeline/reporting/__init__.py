"""The paper's tables and figures, built from a sweep's store without rerunning any stage.

collect   what the store holds for every cell of a sweep (and what it lacks)
tables    Table 2, Table 1 and the held-out accuracy table as Markdown, CSV and HTML
curves    learning curves: normalized score and held-out accuracy against preference rounds
mazes     maze figures: learned reward heat maps, the chosen queries, policy rollouts
clips     short GIFs of the best policy per method (CartPole, MuJoCo)
build     all of the above into one folder with an index.md and an index.html
"""
