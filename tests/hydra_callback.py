"""A Hydra callback for the launcher tests: each job's folder gets the number of jobs the
callback object has seen so far (``jobs_seen.txt``), so a test can tell whether a job started
from the sweep's state (1) or from an object an earlier job in the same process changed."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback


class JobCounter(Callback):
    def __init__(self) -> None:
        self.seen = 0

    def on_job_end(self, config: Any, job_return: Any, **kwargs: Any) -> None:
        self.seen += 1
        out = Path(config.hydra.runtime.output_dir)
        (out / "jobs_seen.txt").write_text(str(self.seen))
