"""admitsim's Hydra sweeper: Hydra's basic sweeper without its second composition of the jobs
the entry point has already composed and validated (see :mod:`.sweeper`).

``hydra_plugins`` is a namespace package shared by every Hydra plugin: it has no
``__init__.py`` of its own, or it would hide the launchers installed in site-packages.
"""
