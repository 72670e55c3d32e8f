"""Array type aliases used across the package."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

NDArrayf = npt.NDArray[np.floating]
NDArrayi = npt.NDArray[np.integer]
NDArrayb = npt.NDArray[np.bool_]
