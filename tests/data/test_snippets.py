import numpy as np

from opal_pipeline.data.snippets import QueryPool, build_query_pool, valid_snippet_starts


def test_snippets_never_cross_episodes():
    episodes = np.array([0, 0, 0, 1, 1, 1, 1, 2], dtype=np.int64)
    assert valid_snippet_starts(episodes, 3).tolist() == [0, 3, 4]


def test_pool_pairs_are_distinct_and_heldout_disjoint(tmp_path):
    rng = np.random.default_rng(0)
    pool = build_query_pool(np.zeros(1000, dtype=np.int64), 10, 50, 300, 20, rng)
    assert len(pool.snippet_starts) == 50 and len(pool.left) == 300
    pairs = {tuple(sorted(p)) for p in zip(pool.left.tolist(), pool.right.tolist())}
    assert len(pairs) == 300 and all(a != b for a, b in pairs)
    heldout = set(pool.heldout_left_starts) | set(pool.heldout_right_starts)
    assert not heldout & set(pool.snippet_starts.tolist())
    pool.write(tmp_path)
    again = QueryPool.read(tmp_path)
    np.testing.assert_array_equal(again.left, pool.left)
    assert again.length == 10
