"""dynmarker-bench study's store: durable rows, a torn last line, which studies share a DIR."""

from __future__ import annotations

import json

import pytest

from dynmarker.bench.study_store import ResultsStore, StoreError

GRID = {"start_height_m": [2.5, 6.0], "strategy": ["dynamic"]}
A = {"start_height_m": 2.5, "strategy": "dynamic"}
B = {"start_height_m": 6.0, "strategy": "dynamic"}


def ok(cond, seed, err=0.02):
    return {"condition": cond, "seed": seed, "landed": True, "final_error_m": err}


def test_rows_survive_a_reopen_and_mark_their_tasks_done(tmp_path):
    with ResultsStore(tmp_path, GRID, range(3)) as st:
        st.append(ok(A, 0))
        st.append(ok(B, 2))
        # Written through at once: another reader sees both lines before close.
        assert len((tmp_path / "results.jsonl").read_text().splitlines()) == 2
    with ResultsStore(tmp_path, GRID, range(3)) as st:
        assert st.done(A, 0) and st.done(B, 2)
        assert not st.done(A, 1) and not st.done(B, 0)
        # Key order in the condition does not matter.
        assert st.done({"strategy": "dynamic", "start_height_m": 2.5}, 0)
        assert [r["seed"] for r in st.rows_for([A, B], range(3))] == [0, 2]


def test_a_torn_last_line_is_dropped_and_its_task_runs_again(tmp_path):
    with ResultsStore(tmp_path, GRID, range(3)) as st:
        st.append(ok(A, 0))
        st.append(ok(A, 1))
    path = tmp_path / "results.jsonl"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 9])  # killed in the middle of the second row
    with ResultsStore(tmp_path, GRID, range(3)) as st:
        assert st.dropped_partial_line
        assert st.done(A, 0) and not st.done(A, 1)
        st.append(ok(A, 1, err=0.03))
    lines = path.read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[1])["final_error_m"] == 0.03


def test_an_error_row_is_kept_but_its_task_is_not_done(tmp_path):
    with ResultsStore(tmp_path, GRID, range(2)) as st:
        st.append({"condition": A, "seed": 0, "error": "RuntimeError: boom"})
        assert not st.done(A, 0)
        st.append(ok(A, 0))
        assert st.done(A, 0)
        st.append({"condition": A, "seed": 0, "error": "RuntimeError: later"})
        assert st.done(A, 0)  # a finished row is never replaced by an error
    with ResultsStore(tmp_path, GRID, range(2)) as st:
        assert st.done(A, 0) and "error" not in st.rows_for([A], [0])[0]


def test_a_study_over_other_keys_is_refused_new_values_and_seeds_are_not(tmp_path):
    ResultsStore(tmp_path, GRID, range(3)).close()
    with pytest.raises(StoreError, match="same keys only") as exc:
        ResultsStore(tmp_path, {"start_height_m": [2.5], "screen": ["tablet"]}, range(3))
    assert "start_height_m, strategy" in str(exc.value)
    bigger = {"start_height_m": [2.5, 10.0], "strategy": ["dynamic", "static_aruco"]}
    ResultsStore(tmp_path, bigger, range(5, 8)).close()
    meta = json.loads((tmp_path / "study.json").read_text())
    assert meta["grid"]["start_height_m"] == [2.5, 6.0, 10.0]
    assert meta["grid"]["strategy"] == ["dynamic", "static_aruco"]
    assert meta["seeds"] == [0, 1, 2, 5, 6, 7]


def test_a_corrupt_store_gets_a_clear_error(tmp_path):
    (tmp_path / "study.json").write_text("{not json")
    with pytest.raises(StoreError, match="not a study file"):
        ResultsStore(tmp_path, GRID, range(1))
    (tmp_path / "study.json").unlink()
    (tmp_path / "results.jsonl").write_text('{"seed": 1}\n')
    with pytest.raises(StoreError, match="results.jsonl:1: not a study row"):
        ResultsStore(tmp_path, GRID, range(1))


def test_read_only_changes_nothing_while_a_study_writes(tmp_path):
    with ResultsStore(tmp_path, GRID, range(3)) as st:
        st.append(ok(A, 0))
    path = tmp_path / "results.jsonl"
    torn = path.read_bytes() + b'{"condition": {"start_he'  # a row being written now
    path.write_bytes(torn)
    meta = (tmp_path / "study.json").read_text()
    with pytest.raises(StoreError, match="holds no study"):
        ResultsStore(tmp_path / "none", GRID, [0], read_only=True)
    ro = ResultsStore(tmp_path, {"start_height_m": [9.0], "strategy": ["dynamic"]}, [5], True)
    assert ro.done(A, 0) and ro.dropped_partial_line
    with pytest.raises(StoreError, match="read-only"):
        ro.append(ok(A, 1))
    ro.close()
    assert path.read_bytes() == torn and (tmp_path / "study.json").read_text() == meta
