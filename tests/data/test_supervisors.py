"""User-defined supervisors: import, contract checks and readable errors."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

from opal_pipeline.data.supervisors import SupervisorError, load_supervisor


def _module(folder, name, body):
    (folder / f"{name}.py").write_text(textwrap.dedent(body))


def test_per_transition_score_from_the_workflow_folder(tmp_path):
    _module(tmp_path, "prefs", """
        import numpy as np
        def up(next_observations):
            return next_observations[:, 1]
        def with_actions(next_observations, actions, observations):
            return next_observations[:, 0] - (actions ** 2).sum(1)
    """)
    sup = load_supervisor("prefs:up", tmp_path)
    assert sup.kind == "transition"
    nxt = np.array([[0.0, 1.0, 0, 0], [0.0, -1.0, 0, 0]], np.float32)
    np.testing.assert_array_equal(sup.score(None, None, nxt), [1.0, -1.0])
    high = {"observations": nxt[:1], "actions": np.zeros((1, 2)), "next_observations": nxt[:1]}
    low = {"observations": nxt[1:], "actions": np.zeros((1, 2)), "next_observations": nxt[1:]}
    assert sup.prefer_left(high, low) == 1.0
    sup3 = load_supervisor("prefs:with_actions", tmp_path)
    assert sup3.n_args == 3


def test_snippet_comparator(tmp_path):
    _module(tmp_path, "cmp", """
        def compare(left, right):
            return float(left["next_observations"][:, 0].sum() > right["next_observations"][:, 0].sum())
    """)
    sup = load_supervisor("cmp:compare", tmp_path)
    assert sup.kind == "snippets"
    a = {"observations": np.zeros((2, 4)), "actions": np.zeros((2, 2)), "next_observations": np.ones((2, 4))}
    b = {k: v * 0 for k, v in a.items()}
    assert sup.prefer_left(a, b) == 1.0


def test_module_from_the_cwd(tmp_path, monkeypatch):
    other = tmp_path / "cwd"
    other.mkdir()
    _module(other, "cwd_prefs", "def s(next_observations):\n    return next_observations[:, 0]\n")
    monkeypatch.chdir(other)
    assert load_supervisor("cwd_prefs:s", tmp_path / "nowhere").kind == "transition"


@pytest.mark.parametrize("spec,body,message", [
    ("nope:f", None, "module 'nope' not found"),
    ("m:missing", "def f(x):\n    return x[:, 0]\n", "has no attribute 'missing'"),
    ("m:f", "def f(next_observations):\n    return next_observations\n", r"returned shape \(3, 4\)"),
    ("m:f", "def f(a, b, c, d):\n    return a[:, 0]\n", "takes 4 positional"),
    ("m:f", "def f(x):\n    raise KeyError('boom')\n", "failed: KeyError"),
    ("m:f", "raise ImportError('broken dependency')\n", "importing .*m.py failed"),
    ("m:f", "import numpy as np\ndef f(x):\n    return np.full(len(x), np.nan)\n", "non-finite"),
    ("m:f", "f = 3\n", "not a function"),
    ("justamodule", None, "expected 'module:function'"),
])
def test_errors_name_the_spec_and_the_problem(tmp_path, spec, body, message):
    if body is not None:
        _module(tmp_path, "m", body)
    with pytest.raises(SupervisorError, match=message):
        load_supervisor(spec, tmp_path)
