"""Provenance: file checksums and the code state (commit, dirty tree, lock file hash)."""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

from stockvol import provenance


def _git(repo: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)


def test_code_state_commit_dirty_and_lock(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    repo.mkdir()
    lock_file = repo / "requirements.lock"
    lock_file.write_text("numpy==2.4.6\n")
    _git(repo, "init", "-q")
    _git(repo, "add", "requirements.lock")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "x")
    state = provenance.code_state(repo, lock_file)
    assert state["commit"] and len(str(state["commit"])) == 40
    assert state["dirty"] is False
    assert state["lock_sha256"] == hashlib.sha256(b"numpy==2.4.6\n").hexdigest()
    (repo / "new_module.py").write_text("x = 1\n")
    assert provenance.code_state(repo, lock_file)["dirty"] is True


def test_code_state_outside_a_checkout(tmp_path: Path) -> None:
    state = provenance.code_state(tmp_path, tmp_path / "requirements.lock")
    assert state == {"commit": None, "dirty": None, "lock_file": "requirements.lock", "lock_sha256": None}


def test_code_state_of_this_repository_has_the_lock() -> None:
    assert provenance.code_state()["lock_sha256"] == provenance.sha256(provenance.LOCK_FILE)
