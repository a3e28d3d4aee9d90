"""User-defined supervisors: a workflow names its own ground truth as ``module:function``.

Contract
--------
``load_supervisor(spec, base_dir)`` imports ``function`` from ``module`` and returns a
:class:`Supervisor`.  ``module`` is a dotted module name or a ``.py`` path; it is looked up
first in `base_dir` (the workflow's folder), then in the current working directory, then on
``sys.path``.  The function is one of two kinds:

* a **per-transition score** ``f(next_observations)``, ``f(next_observations, actions)`` or
  ``f(next_observations, actions, observations)`` of arrays (N, D), (N, A), (N, D) returning
  (N,) finite numbers; a snippet's score is the sum over its transitions.  Mark nothing: this
  is the default kind.
* a **snippet comparator** ``f(left, right) -> float``: ``left`` and ``right`` are dicts of
  arrays ``observations`` (L, D), ``actions`` (L, A), ``next_observations`` (L, D) of one
  snippet each; it returns the probability (or a 0/1 label) that ``left`` is preferred.  Mark
  it by setting the attribute ``f.compares_snippets = True`` (or name its first two
  parameters ``left`` and ``right``).

The function is called once on a tiny sample (3 transitions of the given dimensions, or
two 3-step snippets) and a wrong signature, output shape or non-finite output is a
``SupervisorError`` that names `spec` and says what was expected.  Supervisors run in the
labeler only; the reward learner never sees them.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np


class SupervisorError(ValueError):
    """A supervisor spec that does not import or does not follow the contract."""


@dataclass(frozen=True)
class Supervisor:
    """kind: "transition" (score(next_obs, actions, obs) -> (N,)) or "snippets"
    (compare(left, right) -> P(left preferred)); spec: the 'module:function' it came from."""

    spec: str
    kind: str
    function: Callable[..., Any]
    n_args: int

    def score(self, observations: np.ndarray, actions: np.ndarray,
              next_observations: np.ndarray) -> np.ndarray:
        """(N,) float64 per-transition scores (kind "transition" only)."""
        if self.kind != "transition":
            raise SupervisorError(f"supervisor '{self.spec}' compares snippets; it has no per-transition score")
        args = (next_observations, actions, observations)[: self.n_args]
        return np.asarray(self.function(*args), dtype=np.float64).reshape(-1)

    def prefer_left(self, left: dict[str, np.ndarray], right: dict[str, np.ndarray]) -> float:
        """P(left preferred) in [0, 1] for two snippets (dicts of (L, .) arrays)."""
        if self.kind == "snippets":
            return float(self.function(left, right))
        a = self.score(left["observations"], left["actions"], left["next_observations"]).sum()
        b = self.score(right["observations"], right["actions"], right["next_observations"]).sum()
        return 1.0 if a > b else 0.0 if a < b else 0.5


def _import_module(module: str, base_dir: Path, spec: str):
    candidates = []
    if module.endswith(".py"):
        path = Path(module)
        candidates = [path] if path.is_absolute() else [base_dir / path, Path.cwd() / path]
    else:
        rel = Path(*module.split("."))
        candidates = [base_dir / f"{rel}.py", base_dir / rel / "__init__.py",
                      Path.cwd() / f"{rel}.py", Path.cwd() / rel / "__init__.py"]
    for path in candidates:
        if path.is_file():
            name = f"opal_supervisor_{abs(hash(str(path.resolve())))}"
            loader_spec = importlib.util.spec_from_file_location(name, path)
            mod = importlib.util.module_from_spec(loader_spec)
            sys.modules[name] = mod
            try:
                loader_spec.loader.exec_module(mod)
            except Exception as err:
                sys.modules.pop(name, None)
                raise SupervisorError(f"supervisor '{spec}': importing {path} failed: "
                                      f"{type(err).__name__}: {err}") from err
            return mod
    if module.endswith(".py"):
        raise SupervisorError(f"supervisor '{spec}': no file {module} in {base_dir} or {Path.cwd()}")
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise SupervisorError(f"supervisor '{spec}': module '{module}' not found in {base_dir}, "
                              f"{Path.cwd()} or on sys.path ({err})") from err
    except Exception as err:
        raise SupervisorError(f"supervisor '{spec}': importing '{module}' failed: "
                              f"{type(err).__name__}: {err}") from err


def load_supervisor(spec: str, base_dir: Path, obs_dim: int = 4, act_dim: int = 2) -> Supervisor:
    """Import and check the supervisor `spec` ('module:function'); see the module docstring.

    obs_dim, act_dim: the dataset's D and A for the check call on a tiny sample.
    """
    if not isinstance(spec, str) or spec.count(":") != 1 or not all(spec.split(":")):
        raise SupervisorError(f"supervisor '{spec}': expected 'module:function', e.g. 'my_prefs:score'")
    module_name, function_name = spec.split(":")
    module = _import_module(module_name, Path(base_dir), spec)
    function = getattr(module, function_name, None)
    if function is None:
        raise SupervisorError(f"supervisor '{spec}': module '{module_name}' has no attribute '{function_name}'")
    if not callable(function):
        raise SupervisorError(f"supervisor '{spec}': '{function_name}' is a {type(function).__name__}, not a function")
    try:
        params = list(inspect.signature(function).parameters.values())
    except (TypeError, ValueError):
        params = []
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    names = [p.name for p in positional]
    compares = bool(getattr(function, "compares_snippets", False)) or names[:2] == ["left", "right"]

    rng = np.random.default_rng(0)
    sample = {"observations": rng.standard_normal((3, obs_dim)).astype(np.float32),
              "actions": rng.uniform(-1, 1, (3, act_dim)).astype(np.float32),
              "next_observations": rng.standard_normal((3, obs_dim)).astype(np.float32)}
    if compares:
        other = {k: v[::-1].copy() for k, v in sample.items()}
        try:
            out = np.asarray(function(sample, other), dtype=np.float64)
        except Exception as err:
            raise SupervisorError(f"supervisor '{spec}': calling it as compare(left, right) on two 3-step "
                                  f"snippets failed: {type(err).__name__}: {err}") from err
        if out.size != 1 or not np.isfinite(out).all() or not 0.0 <= float(out) <= 1.0:
            raise SupervisorError(f"supervisor '{spec}': compare(left, right) returned {out!r}; expected one "
                                  f"number in [0, 1] (P(left preferred))")
        return Supervisor(spec, "snippets", function, 2)

    has_varargs = any(p.kind == p.VAR_POSITIONAL for p in params)
    n_args = 3 if has_varargs else len(positional)
    if not 1 <= n_args <= 3:
        raise SupervisorError(f"supervisor '{spec}': it takes {n_args} positional argument(s); expected "
                              f"score(next_observations[, actions[, observations]]) or compare(left, right)")
    supervisor = Supervisor(spec, "transition", function, n_args)
    try:
        out = np.asarray(function(*(sample["next_observations"], sample["actions"],
                                    sample["observations"])[:n_args]))
    except Exception as err:
        raise SupervisorError(f"supervisor '{spec}': calling it on next_observations (3, {obs_dim})"
                              f"{', actions (3, %d)' % act_dim if n_args > 1 else ''} failed: "
                              f"{type(err).__name__}: {err}") from err
    if out.shape != (3,):
        raise SupervisorError(f"supervisor '{spec}': returned shape {out.shape} for 3 transitions; "
                              f"expected (3,), one score per transition")
    if not np.issubdtype(out.dtype, np.number) or not np.isfinite(out.astype(np.float64)).all():
        raise SupervisorError(f"supervisor '{spec}': returned non-finite or non-numeric scores {out!r}")
    return supervisor
