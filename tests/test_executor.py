"""The Dask executor: ordered map, chunking, errors, unreachable scheduler, worker-count
independence."""

from __future__ import annotations

import socket

import pytest

from pipeline.errors import PipelineError
from pipeline.executor import Executor, ExecutorConfig


def _square(x):
    return x * x


def _fail_on_three(x):
    if x == 3:
        raise ValueError("three")
    return x


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def threads():
    with Executor(ExecutorConfig(workers=2, processes=False)) as ex:
        yield ex


def test_map_keeps_order_with_any_chunking(threads):
    items = list(range(23))
    want = [x * x for x in items]
    assert threads.map(_square, items) == want
    assert threads.map(_square, items, chunk_size=5) == want
    assert threads.map(_square, []) == []
    assert threads.n_workers == 2


def _answer():
    return 42


def test_on_every_worker(threads):
    assert threads.on_every_worker(_answer) == [42, 42]


def test_map_raises_the_function_error(threads):
    with pytest.raises(ValueError, match="three"):
        threads.map(_fail_on_three, range(6), chunk_size=2)


def test_unreachable_scheduler_is_one_line_pipeline_error():
    address = f"tcp://127.0.0.1:{_free_port()}"
    with pytest.raises(PipelineError) as err:
        with Executor(ExecutorConfig(scheduler=address, connect_timeout=0.3)):
            pass
    msg = str(err.value)
    assert "\n" not in msg and address in msg and "cannot reach" in msg


def test_bad_scheduler_address_is_one_line_pipeline_error():
    for address, words in (("xyz://1.2.3.4:1", "unknown address scheme"), ("no-port", "cannot reach")):
        with pytest.raises(PipelineError) as err:
            Executor(ExecutorConfig(scheduler=address, connect_timeout=0.3)).start()
        assert words in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("kw", [dict(workers=0), dict(workers=1.5), dict(scheduler=" "), dict(connect_timeout=0)])
def test_bad_config(kw):
    with pytest.raises(PipelineError):
        ExecutorConfig(**kw)


def test_not_started():
    with pytest.raises(PipelineError, match="not started"):
        Executor(ExecutorConfig(workers=1)).map(_square, [1])


@pytest.mark.slow
def test_process_cluster_same_results_on_1_2_4_workers():
    items = list(range(40))
    results = []
    for n in (1, 2, 4):
        with Executor(ExecutorConfig(workers=n)) as ex:
            assert ex.n_workers == n
            results.append(ex.map(_square, items, chunk_size=3))
    assert results[0] == results[1] == results[2] == [x * x for x in items]
