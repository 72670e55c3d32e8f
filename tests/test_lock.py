"""The pinned environment: requirements.lock covers pyproject.toml, every pin is hashed, the conda env agrees."""

from __future__ import annotations

import tomllib

import pytest
from packaging.requirements import Requirement

from stockvol import lock

LOCK_TEXT = lock.LOCK_FILE.read_text()
PYPROJECT = tomllib.loads((lock.REPO / "pyproject.toml").read_text())


def _declared() -> list[str]:
    project = PYPROJECT["project"]
    return project["dependencies"] + project["optional-dependencies"]["dev"] + PYPROJECT["build-system"]["requires"]


@pytest.mark.parametrize("spec", _declared())
def test_lock_pins_satisfy_pyproject(spec: str) -> None:
    req = Requirement(spec)
    pins = lock.parse_lock(LOCK_TEXT)
    name = lock.normalise(req.name)
    assert name in pins, f"{name} is declared in pyproject.toml but not locked: run `make lock`"
    assert req.specifier.contains(pins[name], prereleases=True), f"{name}=={pins[name]} outside {req.specifier}"


def test_every_pin_has_a_hash() -> None:
    assert len(lock.parse_lock(LOCK_TEXT)) > 50
    assert lock.unhashed_pins(LOCK_TEXT) == []


def test_lock_is_for_python_311() -> None:
    assert "pip-compile with Python 3.11" in LOCK_TEXT
    for option in lock.COMPILE_OPTIONS:
        assert option.lstrip("-").split("=")[0] in LOCK_TEXT, option


def test_conda_env_agrees_with_lock() -> None:
    assert lock.CONDA_ENV.read_text() == lock.conda_env(lock.parse_lock(LOCK_TEXT)), "run `make lock`"


def test_unhashed_pin_is_found() -> None:
    text = "a==1 \\\n    --hash=sha256:00\n    # via b\nb==2\n    # via c\n"
    assert lock.parse_lock(text) == {"a": "1", "b": "2"}
    assert lock.unhashed_pins(text) == ["b"]
