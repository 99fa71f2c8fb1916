"""The one parallel runner: the pool equals the in-process loop, in input order, one state per
worker, SIGINT ignored in workers, errors re-raised."""

from __future__ import annotations

import os
import signal
import time
import uuid
from typing import Any

import pytest

from lyapunov_policy.parallel import default_chunk_size, run_parallel


def init_state(offset: int) -> dict[str, Any]:
    return {"offset": offset, "pid": os.getpid(), "id": uuid.uuid4().hex}


def solve_item(state: dict[str, Any], x: int) -> tuple[int, int, str, bool]:
    if x < 0:
        raise ValueError(f"bad item {x}")
    time.sleep(0.01 * (x % 3))  # chunks finish out of order
    ignored = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    return x + state["offset"], state["pid"], state["id"], ignored


def test_pool_equals_the_in_process_loop_in_input_order():
    items = list(range(12))
    seen: list[int] = []
    serial = run_parallel(init_state, (100,), solve_item, items, workers=1)
    pool = run_parallel(
        init_state, (100,), solve_item, items, workers=2, chunk_size=1,
        on_result=lambda r: seen.append(r[0]),
    )  # fmt: skip
    assert [r[0] for r in serial] == [r[0] for r in pool] == [x + 100 for x in items]
    assert sorted(seen) == [r[0] for r in pool]  # on_result saw every result once
    assert {r[1] for r in serial} == {os.getpid()} and not serial[0][3]
    pids = {r[1] for r in pool}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    # one state per worker process (built by the initializer, not per item or chunk)
    assert len({r[2] for r in pool}) == len(pids)
    assert all(r[3] for r in pool)  # workers ignore Ctrl-C: it is the parent's


def test_given_state_and_tally_in_process():
    state = init_state(5)
    out = run_parallel(init_state, (0,), solve_item, [1, 2, 3], state=state, tally=lambda r: "n")
    assert [r[0] for r in out] == [6, 7, 8] and {r[2] for r in out} == {state["id"]}


def test_an_error_in_a_worker_is_re_raised():
    with pytest.raises(ValueError, match="bad item -1"):
        run_parallel(init_state, (0,), solve_item, [1, -1, 2, 3], workers=2, chunk_size=1)


def mark_item(folder: str, x: int) -> int:
    time.sleep(0.3)
    open(os.path.join(folder, f"{x}.done"), "w").close()
    return x


def interrupt(result: int) -> None:
    raise KeyboardInterrupt  # Ctrl-C in the parent while the pool runs


def test_ctrl_c_cancels_the_queued_chunks(tmp_path):
    try:
        run_parallel(
            str, (tmp_path,), mark_item, list(range(40)), workers=2, chunk_size=1,
            on_result=interrupt,
        )  # fmt: skip
    except KeyboardInterrupt:
        pass  # the exception (and with it the pool) is dropped here, as in a script
    else:
        pytest.fail("the interrupt was not re-raised")
    time.sleep(2.0)  # 13 more items would run in this time if the queue were not cancelled
    # the first result, plus at most the chunks running or handed to the workers' call queue
    assert len(list(tmp_path.iterdir())) <= 6


def test_default_chunks():
    assert default_chunk_size(1000, 2) == 16  # capped
    assert default_chunk_size(40, 2) == 3  # about 8 chunks per worker
    assert default_chunk_size(3, 4) == 1
    assert default_chunk_size(100, 1, max_size=8) == 8
