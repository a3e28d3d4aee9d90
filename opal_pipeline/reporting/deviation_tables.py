"""Cells learned with a deviation from their protocol, beside the protocol's own cells.

A deviation (`ResultRow.deviation`, e.g. "dead ReLU heads redrawn") changes how a reward is
learned, not the data, the policies' settings or the GT normaliser, so its rows keep their
variant and are normalized by that variant's GT-reward policies. They stay out of Tables 1-3
and the curves (those show the protocol) and are shown here, per seed, next to the cells of the
same variant, task, method and dropout head learned at the protocol.
"""

from __future__ import annotations

import math

from opal_pipeline.reporting.results_data import ResultRow
from opal_pipeline.reporting.results_tables import bootstrap_interval, group_rows, normalized_scores, slug
from opal_pipeline.reporting.tables import Table

DEVIATION_NOTE = ("Each deviation row's protocol row has the same variant, task, method and dropout head, learned "
                  "as the protocol says; both are normalized by the variant's GT-reward policies. The two may come "
                  "from different parts, commits and CPUs (the parts table says which), so a seed whose reward "
                  "the deviation leaves unchanged can still differ in the last digits.")


def deviation_tables(rows: list[ResultRow]) -> list[Table]:
    """One table per (deviation, variant, algorithm) with deviation rows: per task and method, the
    normalized score (where policies were trained) and the last round's held-out accuracy, seed
    by seed and as mean [95% bootstrap CI], for the deviation and for the protocol."""
    scores = normalized_scores(rows)
    last = [r for r in rows if not r.round]
    tables = []
    changed_rows = [r for r in last if r.deviation]
    for (deviation, variant, algorithm), changed in group_rows(changed_rows, "deviation", "variant", "algorithm").items():
        seeds = sorted({r.seed for r in changed})
        table = Table(f"deviation_{algorithm}_{slug(deviation)}_{slug(variant)}",
                      f"Deviation from the protocol ({algorithm.upper()}): {deviation}; {variant}",
                      ["task", "method", "measure", "reward learned", *(f"seed {s}" for s in seeds), "mean [95% CI]"],
                      [], note=DEVIATION_NOTE)
        for (task, method), cells in group_rows(changed, "task", "method").items():
            heads = {c.dropout_output for c in cells}
            protocol = [r for r in last if not r.deviation and r.variant == variant and r.task == task
                        and r.method == method and r.algorithm == algorithm and r.dropout_output in heads]
            measures = [("held-out accuracy, last round", lambda r: r.heldout_accuracy_last, 3)]
            if any(math.isfinite(scores[c]) for c in cells):
                measures.insert(0, ("normalized score", lambda r: scores[r], 1))
            for measure, value, digits in measures:
                for label, group in ((deviation, cells), ("protocol", protocol)):
                    by_seed = {r.seed: value(r) for r in group}
                    table.rows.append([task, method, measure, label,
                                       *(_number(by_seed.get(s), digits) for s in seeds),
                                       bootstrap_interval([by_seed[s] for s in seeds if s in by_seed]).text(digits)])
        tables.append(table)
    return tables


def _number(value: float | None, digits: int) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"
