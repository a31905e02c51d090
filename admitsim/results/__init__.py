"""Reading run folders and rebuilding the paper's Tables 2 and 3 from them.

Three modules, one concern each:

* :mod:`admitsim.results.runs`: reading run folders (:func:`collect`, :func:`read_run`,
  :class:`Run`, :class:`Skipped`, :class:`Collection`, :func:`runs_frame`). Only what trials
  wrote is read; nothing is re-run and nothing imports a simulator.
* :mod:`admitsim.results.paper`: the paper's Tables 1-3 (:data:`PAPER`) and the rule that says
  which experiment a run ran, by its setting and not by its ``exp`` label
  (:func:`match_paper`): ``exp=4 k=1800`` is experiment 1.
* :mod:`admitsim.results.tables`: Tables 2 and 3 and the sweep table (:class:`Table`: numbers
  for CSV, strings for Markdown and LaTeX), the report, and :func:`write_tables`.
* :mod:`admitsim.results.compliance`: Table 4 (accuracy against compliance), the push table
  and the push figure, for runs that were pushed or pressed (:func:`table4`,
  :func:`push_table`, :func:`fig_push_displacement`).
* :mod:`admitsim.results.six_axes`: Table 5 (the off-centre payload: orientation sag, torque
  compensation, centre of mass) and its figure (:func:`table5`, :func:`fig_orientation_sag`).

Everything is importable from here: ``from admitsim.results import collect, write_tables``.
"""

from admitsim.results.paper import (
    PAPER,
    PAPER_M_KG,
    PAPER_PAYLOAD_KG,
    PaperExperiment,
    match_paper,
    paper_experiment,
)
from admitsim.results.runs import (
    Collection,
    Run,
    Skipped,
    collect,
    find_run_dirs,
    read_run,
    runs_frame,
)
from admitsim.results.compliance import (
    fig_contact_force,
    fig_push_displacement,
    push_table,
    table4,
)
from admitsim.results.six_axes import fig_orientation_sag, table5
from admitsim.results.tables import (
    Table,
    general_table,
    report_markdown,
    table2,
    table3,
    tables_for,
    write_tables,
)

__all__ = [
    "PAPER",
    "PAPER_M_KG",
    "PAPER_PAYLOAD_KG",
    "Collection",
    "PaperExperiment",
    "Run",
    "Skipped",
    "Table",
    "collect",
    "find_run_dirs",
    "fig_orientation_sag",
    "fig_contact_force",
    "fig_push_displacement",
    "general_table",
    "match_paper",
    "paper_experiment",
    "push_table",
    "read_run",
    "report_markdown",
    "runs_frame",
    "table2",
    "table3",
    "table4",
    "table5",
    "tables_for",
    "write_tables",
]
