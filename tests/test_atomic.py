"""rp.atomic: a target is replaced whole or not at all, and no temporary file stays behind."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
import torch
from roadside_perception.atomic import atomic_open, write_bytes, write_text
from roadside_perception.tracking.flow import FlowPrior, load_flow, save_flow


def test_writes_and_replaces_whole_files(tmp_path: Path) -> None:
    target = tmp_path / "new" / "dir" / "a.json"  # parents are created
    write_text(target, "first\n")
    assert target.read_text(encoding="utf-8") == "first\n"
    write_bytes(target, b"second")
    assert target.read_bytes() == b"second"
    with atomic_open(target, "w", newline="") as f:
        f.write("a,b\r\n")
    assert target.read_bytes() == b"a,b\r\n"  # newline="" writes what it is given
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.json"]


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "model.pt"
    write_bytes(target, b"old complete file")
    with pytest.raises(RuntimeError, match="disk full"), atomic_open(target, "wb") as f:
        f.write(b"half of the new")
        assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # staged beside
        raise RuntimeError("disk full")
    assert target.read_bytes() == b"old complete file"
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]


def test_two_open_writers_never_share_a_temporary_and_the_last_wins(tmp_path: Path) -> None:
    target = tmp_path / "cache.onnx"
    with atomic_open(target, "wb") as a, atomic_open(target, "wb") as b:
        a.write(b"A" * 10)
        b.write(b"B" * 5)
        assert a.name != b.name
    assert target.read_bytes() == b"A" * 10  # a's block closed last
    assert [p.name for p in tmp_path.iterdir()] == ["cache.onnx"]


def test_permissions_follow_the_umask_like_any_new_file(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        write_text(tmp_path / "manifest.json", "{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "manifest.json").stat().st_mode) == 0o644  # not mkstemp's 0600


def test_only_write_modes(tmp_path: Path) -> None:
    for mode in ("a", "r", "w+", "x"):
        with pytest.raises(ValueError, match=repr(mode)), atomic_open(tmp_path / "f", mode):
            pass
    assert not list(tmp_path.iterdir())


def test_users_of_the_module_write_through_it(tmp_path: Path) -> None:
    """A torch checkpoint and a flow prior round-trip through the atomic writers with nothing
    left beside them."""
    from roadside_perception.model.train.checkpoint import save_checkpoint_file
    ckpt = tmp_path / "ck" / "last.pt"
    ckpt.parent.mkdir()
    save_checkpoint_file({"format": "x", "w": torch.arange(3.0)}, ckpt)
    assert torch.equal(torch.load(ckpt, weights_only=True)["w"], torch.arange(3.0))
    save_flow(FlowPrior(3.0, 3, 50, 1.0, 0.5), tmp_path / "flow.json")
    load_flow(FlowPrior(3.0, 3, 50, 1.0, 0.5), tmp_path / "flow.json")
    leftovers = [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    assert not leftovers
