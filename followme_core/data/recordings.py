"""Reading and checking recordings in the data set's ``(T, N, 5)`` layout.

Each recording is float ``[T, N, 5]``: x, y in feet (map frame), then a one-hot class
(ego, lead, other). Row 0 is the ego in every frame; row 1, when the data set has a lead, the lead.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from followme_core.data.numpy_files import read_npy
from followme_core.errors import DataError
from followme_core.scene import VehicleClass


def load_recording(path: Path, require_lead: bool = True) -> np.ndarray:
    """Load and check one ``.npy`` recording; DataError names the file and frame of any fault."""
    array = read_npy(path, DataError)
    check_recording(array, str(path), require_lead)
    return array


def check_recording(array: np.ndarray, name: str, require_lead: bool = True) -> None:
    """Raise DataError unless ``array`` is a well-formed ``[T, N, 5]`` recording."""
    if array.ndim != 3 or array.shape[2] != 5:
        raise DataError(f"{name}: expected shape (T, N, 5), got {array.shape}")
    if not np.issubdtype(array.dtype, np.floating):
        raise DataError(f"{name}: expected a float array, got dtype {array.dtype}")
    if array.dtype.itemsize < 4:
        raise DataError(f"{name}: dtype {array.dtype} rounds positions (to 4 ft at 5,000 ft); save the recording as float32 or float64")
    min_rows = 2 if require_lead else 1
    if array.shape[0] == 0 or array.shape[1] < min_rows:
        raise DataError(f"{name}: needs at least one frame and {min_rows} vehicle rows, got shape {array.shape}")
    bad = ~np.isfinite(array)
    if bad.any():
        frame, row, col = np.argwhere(bad)[0]
        raise DataError(f"{name}: NaN or inf at frame {frame}, row {row}, column {col}")
    onehot = array[..., 2:]
    broken = ~(np.isin(onehot, (0.0, 1.0)).all(-1) & (onehot.sum(-1) == 1))
    if broken.any():
        frame, row = np.argwhere(broken)[0]
        raise DataError(f"{name}: broken one-hot class at frame {frame}, row {row}: {onehot[frame, row].tolist()}")
    classes = onehot.argmax(-1)
    for row, cls, label in ((0, VehicleClass.EGO, "ego"), (1, VehicleClass.LEAD, "lead"))[:min_rows]:
        wrong = np.flatnonzero(classes[:, row] != cls)
        if wrong.size:
            raise DataError(f"{name}: row {row} must be the {label} in every frame; missing at frame {wrong[0]}")
