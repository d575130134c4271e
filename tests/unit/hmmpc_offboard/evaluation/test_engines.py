"""The local engine's recovery when its process pool breaks at an awkward moment."""

from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool

import pytest

from hmmpc_offboard.evaluation import engines
from hmmpc_offboard.evaluation.engines import LocalEngine, RunFailure


class _BreaksOnSubmit:
    """A synchronous stand-in for ProcessPoolExecutor whose first pool breaks on its
    ``break_at``-th submit: the race CI hit, a worker dying between a wait and a submit."""

    pools = 0

    def __init__(self, max_workers, initializer=None):
        type(self).pools += 1
        self._first = type(self).pools == 1
        self._submits = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def submit(self, fn, task):
        self._submits += 1
        if self._first and self._submits == 3:
            raise BrokenProcessPool("a child process terminated abruptly")
        fut = Future()
        fut.set_result(fn(task))
        return fut


def test_a_pool_that_breaks_on_submit_loses_no_run_and_reports_none_twice(monkeypatch):
    monkeypatch.setattr(engines, "ProcessPoolExecutor", _BreaksOnSubmit)
    _BreaksOnSubmit.pools = 0
    done = []
    LocalEngine(2, run=lambda t: f"out{t}").run(list(range(6)), lambda t, o: done.append((t, o)))
    assert sorted(done) == [(t, f"out{t}") for t in range(6)]
    assert _BreaksOnSubmit.pools >= 2  # it did break and recover


def test_workers_out_of_range_names_the_allowed_range():
    with pytest.raises(Exception, match=r"workers = 0: allowed integers in \[1, 256\]"):
        LocalEngine(0)


def test_a_run_function_that_raises_is_an_error_row():
    def boom(task):
        raise ValueError("bad run")

    done = []
    LocalEngine(1, run=boom).run([1], lambda t, o: done.append(o))
    assert done == [RunFailure("error", "ValueError: bad run")]
