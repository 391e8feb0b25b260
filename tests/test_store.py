"""The run store (mpcbench/store.py): fingerprints, keys, and one file per finished run.

Reference: the behaviour stated in the module's docstring, checked on files written and
corrupted by hand.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from mpcbench import store
from mpcbench.errors import InputError
from mpcbench.store import RunStore, fingerprint, run_key


def test_arrays_are_fingerprinted_by_shape_dtype_and_content() -> None:
    a = np.array([[1.0, 2.0]])
    print_a = fingerprint(a)
    assert print_a["shape"] == [1, 2] and print_a["dtype"] == "float64"
    assert len(print_a["sha256"]) == 64
    assert fingerprint(a.copy()) == print_a
    assert fingerprint(np.asfortranarray(a.T).T) == print_a  # layout does not matter
    for other in (a.reshape(2, 1), a.astype(np.float32), np.array([[1.0, 2.5]])):
        assert fingerprint(other) != print_a


def test_fingerprints_of_containers_and_scalars() -> None:
    assert fingerprint({"b": 1, "a": [2, (3.5, None)]}) == {"a": [2, [3.5, None]], "b": 1}
    assert list(fingerprint({"b": 1, "a": 2})) == ["a", "b"]  # sorted by key
    assert fingerprint({1: "x"}) == {"1": "x"}
    assert fingerprint({2: "x", "a": 1}) == {"2": "x", "a": 1}  # keys of mixed types
    assert fingerprint(np.float64(0.5)) == 0.5 and fingerprint(np.int64(3)) == 3
    assert fingerprint(True) is True and fingerprint("s") == "s"
    with pytest.raises(TypeError, match="run key: cannot fingerprint set"):
        fingerprint({1, 2})


def test_the_key_is_24_hex_digits_of_the_parts_and_the_format(monkeypatch) -> None:
    key = run_key({"a": 1, "b": np.zeros(2)})
    assert len(key) == 24 and int(key, 16) >= 0
    assert run_key({"b": np.zeros(2), "a": 1}) == key  # order of the parts
    assert run_key({"a": 1, "b": np.zeros(3)}) != key
    monkeypatch.setattr(store, "FORMAT", store.FORMAT + 1)
    assert run_key({"a": 1, "b": np.zeros(2)}) != key  # a new store format recomputes


def test_a_store_without_a_folder_keeps_nothing() -> None:
    none = RunStore(None)
    none.prepare()
    none.put("k", {"x": 1})
    assert none.get("k") is None
    none.close()


def test_a_run_put_is_got_back_under_its_key_only(tmp_path: Path) -> None:
    runs = RunStore(tmp_path / "a" / "runs")
    runs.prepare()  # creates the folders
    runs.put("abc", {"u": [1.0, 2.0]})
    assert runs.get("abc") == {"u": [1.0, 2.0]}
    assert runs.get("abd") is None
    assert sorted(p.name for p in (tmp_path / "a" / "runs").iterdir()) == [".lock", "abc.pkl"]
    runs.put("abc", {"u": [3.0]})  # replaced in place
    assert runs.get("abc") == {"u": [3.0]}
    runs.close()


@pytest.mark.parametrize(
    "content",
    [
        b"",  # a truncated file
        b"not a pickle",
        pickle.dumps(["a", "list"]),
        pickle.dumps({"key": "other", "result": 1}),  # renamed from another key
    ],
    ids=["empty", "garbage", "not-a-dict", "another-key"],
)
def test_an_unreadable_or_foreign_file_is_computed_again(tmp_path: Path, content: bytes) -> None:
    runs = RunStore(tmp_path)
    runs.prepare()
    (tmp_path / "abc.pkl").write_bytes(content)
    assert runs.get("abc") is None
    runs.close()


def test_close_removes_what_a_killed_writer_left_and_frees_the_folder(tmp_path: Path) -> None:
    first = RunStore(tmp_path / "runs")
    first.prepare()
    first.prepare()  # a second prepare of the same store keeps its lock
    first.put("abc", 1)
    (tmp_path / "runs" / "abd.1234.tmp").write_bytes(b"half")
    with pytest.raises(InputError, match=r"results directory .*: in use by another run-study"):
        RunStore(tmp_path / "runs").prepare()
    first.close()
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [".lock", "abc.pkl"]
    first.prepare()  # the same store takes the lock again after close
    with pytest.raises(InputError, match="in use by another run-study"):
        RunStore(tmp_path / "runs").prepare()
    first.close()
    second = RunStore(tmp_path / "runs")
    second.prepare()  # free again
    assert second.get("abc") == 1
    second.close()


def test_a_folder_that_cannot_be_written_is_refused_before_any_run(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match=r"results directory .*file: not writable"):
        RunStore(tmp_path / "file" / "runs").prepare()
