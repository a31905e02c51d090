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
* :mod:`admitsim.results.outputs`: what the tables and figures commands wrote into a folder,
  so that their next call there removes its own stale files (:func:`replace_outputs`).

Everything is importable from here: ``from admitsim.results import collect, write_tables``.
"""

# Each name is imported from its module on first use (PEP 562): importing one module of
# this package (a trial's summary reads admitsim.results.paper) must not import the others,
# and with them pandas (0.18 s of every trial process's start).
_WHERE = {
    "fig_contact_force": "compliance",
    "fig_push_displacement": "compliance",
    "push_table": "compliance",
    "table4": "compliance",
    "PAPER": "paper",
    "PAPER_M_KG": "paper",
    "PAPER_PAYLOAD_KG": "paper",
    "PaperExperiment": "paper",
    "match_paper": "paper",
    "paper_experiment": "paper",
    "Collection": "runs",
    "Run": "runs",
    "Skipped": "runs",
    "collect": "runs",
    "find_run_dirs": "runs",
    "read_run": "runs",
    "runs_frame": "runs",
    "replace_outputs": "outputs",
    "fig_orientation_sag": "six_axes",
    "table5": "six_axes",
    "Table": "tables",
    "general_table": "tables",
    "report_markdown": "tables",
    "table2": "tables",
    "table3": "tables",
    "tables_for": "tables",
    "write_tables": "tables",
}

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
    "replace_outputs",
    "report_markdown",
    "runs_frame",
    "table2",
    "table3",
    "table4",
    "table5",
    "tables_for",
    "write_tables",
]


_MODULES = frozenset(_WHERE.values())


def __getattr__(name: str):
    from importlib import import_module

    if name in _MODULES:  # admitsim.results.tables, say, as after an eager import
        return import_module(f"{__name__}.{name}")
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
