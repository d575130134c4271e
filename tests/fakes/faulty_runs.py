"""Run functions for the engines' fault-isolation tests: importable by worker processes."""

import os

from hmmpc_offboard.evaluation.engines import guarded_run


def crash_on_seed_2(task):
    """Kills its worker process (as a segfault or the OOM killer would) on seed 2."""
    if task.seed == 2:
        os._exit(17)
    return guarded_run(task)


def raise_on_seed_2(task):
    if task.seed == 2:
        raise RuntimeError("injected failure")
    return guarded_run(task)
