import math

import numpy as np
import pytest

from opal_pipeline.preference.acquisition import disagreement, information_gain, random_values, select_batch


def test_disagreement_hand_computed():
    # 4 members; pair 0: 3 of 4 prefer right -> p = .75 -> .1875; pair 1: all agree -> 0;
    # pair 2: split evenly -> .25 (the maximum).
    left = np.array([[0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 1, 1.0]])
    right = np.array([[1, 1, 1, 0], [1, 1, 1, 1], [1, 1, 0, 0.0]])
    np.testing.assert_allclose(disagreement(left, right), [0.1875, 0.0, 0.25])


def test_information_gain_hand_computed():
    ln2 = math.log(2)
    # Members certain and split evenly: H(mean) = ln 2, mean H = ~0 -> ln 2 (maximum).
    split = information_gain(np.array([[0.0, 50.0]]), np.array([[50.0, 0.0]]))
    assert split[0] == pytest.approx(ln2, abs=1e-9)
    # All members agree (same returns): no information, whatever the returns.
    agree = information_gain(np.array([[1.0, 1.0, 1.0]]), np.array([[3.0, 3.0, 3.0]]))
    assert agree[0] == pytest.approx(0.0, abs=1e-12)
    # Two members with p = sigmoid(1) and sigmoid(-1): H(0.5) - H(sigmoid(1)).
    p = 1 / (1 + math.exp(-1))
    h = -(p * math.log(p) + (1 - p) * math.log(1 - p))
    mixed = information_gain(np.array([[0.0, 1.0]]), np.array([[1.0, 0.0]]))
    assert mixed[0] == pytest.approx(ln2 - h, abs=1e-12)
    # Rationality beta scales the return gap: beta = 2 with gap 0.5 equals beta = 1 with gap 1.
    scaled = information_gain(np.array([[0.0, 0.5]]), np.array([[0.5, 0.0]]), beta=2.0)
    assert scaled[0] == pytest.approx(mixed[0], abs=1e-12)


def test_random_values_need_a_generator():
    with pytest.raises(ValueError):
        random_values(np.zeros((3, 2)), np.zeros((3, 2)))
    values = random_values(np.zeros((3, 2)), np.zeros((3, 2)), rng=np.random.default_rng(0))
    assert values.shape == (3,)


def test_batch_avoids_reusing_snippets():
    values = np.array([0.9, 0.8, 0.7, 0.1])
    left = np.array([0, 0, 2, 4])
    right = np.array([1, 3, 3, 5])
    # pair 1 reuses snippet 0, pair 2 reuses nothing chosen so far -> [0, 2]
    assert select_batch(values, left, right, 2).tolist() == [0, 2]
    # asking for more than the fresh pairs fills by value
    assert select_batch(values, left, right, 4).tolist() == [0, 2, 3, 1]
