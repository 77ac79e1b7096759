"""study.store: rows are durable as soon as appended, read back one per id (last written wins),
compaction is idempotent and survives a crash between its two steps, column types are unified, and the
lock keeps a second writer out; study.timeout: a limit stops Python code in any thread."""

from __future__ import annotations

import math
import shutil
import threading
import time

import pyarrow.parquet as pq
import pytest

from nmpc_arm.errors import ParameterError
from nmpc_arm.study.store import ResultStore, StoreBusyError
from nmpc_arm.study.timeout import TrialTimeoutError, call_with_time_limit


def _row(i, status="ok", **extra):
    return {"id": f"id{i}", "status": status, "metric.x": float(i), **extra}


def test_appended_rows_are_on_disk_at_once_and_read_back(tmp_path):
    with ResultStore(tmp_path / "t.parquet") as store:
        for i in range(3):
            part = store.append(_row(i))
            assert pq.read_table(part).to_pylist() == [_row(i)]  # durable before the next trial
        assert store.read()["metric.x"].to_pylist() == [0.0, 1.0, 2.0]
        assert store.done_ids() == {"id0", "id1", "id2"}


def test_last_written_row_of_an_id_wins_and_statuses_filter_done_ids(tmp_path):
    with ResultStore(tmp_path / "t.parquet") as store:
        store.append(_row(1, "error", error="boom"))
        store.append(_row(2))
        assert store.done_ids(("ok",)) == {"id2"}
        store.append(_row(1, "ok", error=""))  # a retried trial
        table = store.compact()
    assert table.num_rows == 2
    assert {r["id"]: r["status"] for r in table.to_pylist()} == {"id1": "ok", "id2": "ok"}


def test_compact_orders_rows_removes_parts_and_is_idempotent(tmp_path):
    path = tmp_path / "t.parquet"
    with ResultStore(path) as store:
        for i in (3, 1, 2):
            store.append(_row(i))
        table = store.compact(order=["id1", "id2", "id3"])
        assert table["id"].to_pylist() == ["id1", "id2", "id3"]
        assert not store.parts_dir.exists() and pq.read_table(path).equals(table)
        assert store.compact(order=["id1", "id2", "id3"]).equals(table)


def test_a_crash_between_writing_the_table_and_removing_parts_leaves_no_duplicate(tmp_path):
    path = tmp_path / "t.parquet"
    with ResultStore(path) as store:
        store.append(_row(1))
        saved = tmp_path / "saved"
        shutil.copytree(store.parts_dir, saved)
        store.compact()
        shutil.copytree(saved, store.parts_dir, dirs_exist_ok=True)  # the parts are back, as after a crash
        store.append(_row(2))
        assert store.read()["id"].to_pylist() == ["id1", "id2"]
        assert store.compact().num_rows == 2


def test_rows_with_different_columns_and_types_become_one_table(tmp_path):
    with ResultStore(tmp_path / "t.parquet") as store:
        store.append({"id": "a", "options.pose": "pose1", "metric.n": 3, "metric.ok": True})
        store.append({"id": "b", "options.pose": "[10.0, 20.0]", "metric.n": 2.5, "metric.extra": math.nan})
        store.append({"id": "c", "options.pose": 4})
        rows = {r["id"]: r for r in store.compact().to_pylist()}
    assert rows["a"]["metric.n"] == 3.0 and rows["b"]["metric.n"] == 2.5 and rows["c"]["metric.n"] is None
    assert rows["c"]["options.pose"] == "4" and rows["a"]["options.pose"] == "pose1"
    assert rows["a"]["metric.extra"] is None and math.isnan(rows["b"]["metric.extra"])


def test_a_second_writer_is_refused_while_the_first_holds_the_table(tmp_path):
    path = tmp_path / "t.parquet"
    with ResultStore(path):
        with pytest.raises(StoreBusyError, match="another sweep"):
            ResultStore(path).__enter__()
    with ResultStore(path) as again:  # released
        assert again.read().num_rows == 0


def _spin(seconds: float) -> str:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        try:
            sum(range(100))
        except Exception:  # the limit is not an Exception: trial code cannot swallow it
            return "swallowed"
    return "finished"


def test_an_expiry_the_call_swallowed_is_sent_again():
    """Python drops an exception raised inside a gc callback or __del__ (Dask's GC diagnostics run one in
    every worker): the first expiry is lost, as here, where the call swallows exactly one BaseException;
    the expiry is re-sent (study.timeout.RESEND_S) and the call still stops well within its 30 s."""
    from nmpc_arm.study.timeout import RESEND_S

    swallowed = []

    def call():
        end = time.perf_counter() + 30.0
        while True:
            try:
                while time.perf_counter() < end:
                    sum(range(100))
                return "finished"
            except BaseException as exc:  # stands in for the interpreter dropping it
                if swallowed:
                    raise
                swallowed.append(exc)

    t0 = time.perf_counter()
    with pytest.raises(TrialTimeoutError):
        call_with_time_limit(call, 0.3)
    assert len(swallowed) == 1 and 0.3 + RESEND_S <= time.perf_counter() - t0 < 5.0


def test_time_limit_stops_a_python_loop_in_a_worker_thread_and_spares_a_quick_call():
    out = {}

    def worker():
        t0 = time.perf_counter()
        try:
            call_with_time_limit(lambda: _spin(30.0), 0.3)
        except TrialTimeoutError as exc:
            out["limit"], out["after_s"] = exc.limit_s, time.perf_counter() - t0
        out["quick"] = call_with_time_limit(lambda: _spin(0.01), 0.2)
        out["after"] = _spin(0.6)  # past the quick call's limit: its timer was disarmed, nothing is raised

    th = threading.Thread(target=worker)
    th.start()
    th.join(20.0)
    assert not th.is_alive()
    assert out["limit"] == 0.3 and 0.3 <= out["after_s"] < 5.0
    assert out["quick"] == "finished" and out["after"] == "finished"
    assert call_with_time_limit(lambda: 7, None) == 7
    with pytest.raises(ParameterError):
        call_with_time_limit(lambda: 7, 0.0)
