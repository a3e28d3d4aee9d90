"""The sweep's score table: last-round rows, then one row per earlier policy round."""

from opal_pipeline.evaluation.summary import CellScore, score_table


def cell(task, method, seed, normalized, round_index=None):
    return CellScore(task, method, "awr", seed, raw_return=normalized, normalized=normalized, round=round_index)


def test_earlier_rounds_get_their_own_rows_after_the_last_round():
    cells = [cell("hopper-random", "random", 0, 90.0, 5), cell("hopper-random", "random", 0, 95.0),
             cell("maze2d-umaze", "random", 0, 40.0), cell("hopper-random", "random", 1, 70.0, 5),
             cell("hopper-random", "gt", 0, 100.0), cell("maze2d-umaze", "random", 0, 30.0, 2)]
    rows = score_table(cells, ["gt", "random"])
    assert [r[0] for r in rows] == ["hopper-random (awr)", "maze2d-umaze (awr)", "maze2d-umaze (awr, round 2)",
                                    "hopper-random (awr, round 5)"]
    assert rows[0][1:] == ["100.0 ± 0.0", "**95.0 ± 0.0**"]
    assert rows[3][1:] == ["—", "**80.0 ± 10.0**"]  # the round-5 cells alone (population std), GT has no rounds


def test_a_curve_only_sweep_still_prints_its_scores():
    """reward.last_round_policy: false trains earlier rounds only; the table used to come out empty."""
    rows = score_table([cell("halfcheetah-random", "random", s, 100.0 + s, 5) for s in range(3)], ["random"])
    assert rows == [["halfcheetah-random (awr, round 5)", "**101.0 ± 0.8**"]]
