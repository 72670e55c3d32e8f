"""The README's reference tables match the code: the volumes.csv columns, and every flag the code sets."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from stockvol import align, bundle, qa, validate, volume

README = (Path(__file__).parents[1] / "README.md").read_text()
STOCKVOL = Path(volume.__file__).parents[1]  # stockvol/ (volume is a package)


def test_readme_lists_the_volumes_csv_columns_in_the_files_order() -> None:
    table = README.split("<!-- volumes.csv columns -->")[1].split("<!-- end of volumes.csv columns -->")[0]
    names = [n for row in table.splitlines()[3:] for n in re.findall(r"`(\w+)`", row.split("|")[1])]
    assert tuple(names) == volume.VOLUME_COLUMNS


def _flags_set_by_the_code() -> set[str]:
    """Flag constants of the stage modules, plus every literal appended to a ``flags`` list in stockvol/."""
    found = {v for m in (bundle, validate, align) for k, v in vars(m).items() if k.startswith("FLAG_")}
    found |= {qa.UNUSABLE, *qa.UNUSABLE_REASONS}
    for path in STOCKVOL.rglob("*.py"):
        found |= set(re.findall(r"(?:flags|out\[t\])\.append\(\"([a-z_]+)\"\)", path.read_text()))
    found |= set(volume.dynamic_mask(np.zeros((1, 8, 8))).flags)  # one date: the whole-AOI fallback
    return found


@pytest.mark.allow_warnings  # the one-date dynamic mask logs its fallback
def test_readme_explains_every_flag_the_code_sets() -> None:
    flags = _flags_set_by_the_code()
    assert {"unusable", "no_pair", "low_ncc", "scene_not_linked", "volume_jump", "negative_slope"} <= flags
    # a flag may carry its stage's prefix in the README (align_low_ncc, bundle:too_few_tracks)
    missing = sorted(f for f in flags if not re.search(rf"`[^`\n]*(?<![a-z]){f}(?![a-z_])[^`\n]*`", README))
    assert not missing, f"flags set by the code but not in README.md: {missing}"
