# A user-defined supervisor: the ground truth of workflows/examples/stay_right.yaml.
import numpy as np

def stay_right(next_observations, actions):
    """(N, 4) maze states, (N, 2) actions -> (N,) score: be far right, move gently."""
    return next_observations[:, 0] - 0.1 * np.square(actions).sum(axis=1)
