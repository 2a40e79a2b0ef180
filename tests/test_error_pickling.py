"""Typed errors survive pickling, so that a worker's error reaches the driver as itself."""

from __future__ import annotations

import multiprocessing
import pickle
from concurrent.futures import ProcessPoolExecutor

import pytest

from kinbi.errors import FrameNotFoundError, UnknownNameError
from kinbi.tasks import make_task


@pytest.mark.parametrize("error", [UnknownNameError("task", "lfit", ["lift", "transport"]),
                                   FrameNotFoundError("tcp", ["base", "flange"])])
def test_unknown_names_pickle_by_their_arguments(error):
    back = pickle.loads(pickle.dumps(error))
    assert type(back) is type(error)
    assert (back.kind, back.name, back.valid) == (error.kind, error.name, error.valid)
    assert str(back) == str(error)


def test_a_workers_unknown_task_reaches_the_driver_as_itself():
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        with pytest.raises(UnknownNameError, match="unknown task 'lfit'; valid: .*lift"):
            pool.submit(make_task, "lfit").result()
