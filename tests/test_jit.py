"""numba made ready without scipy.linalg: in a fresh process, as the plant's process and a
batch slot start."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from pilead_fmi.analysis import lowpass

FRESH = """
import json, sys
import numpy as np
from pilead_fmi import analysis, kernel
analysis.prewarm()
hidden = "scipy.linalg" not in sys.modules
x = np.sin(np.arange(500) * 0.05) + np.cos(np.arange(500) * 0.9)
y = analysis.lowpass(x, 50.0, 1e-3).tolist()
import scipy.linalg  # imports as usual afterwards
print(json.dumps({"hidden": hidden, "y": y, "after": "scipy.linalg" in sys.modules}))
"""


@pytest.mark.slow
def test_numba_loads_without_scipy_linalg_and_the_kernels_read_the_same():
    done = subprocess.run([sys.executable, "-c", FRESH], capture_output=True, text=True,
                          check=True)
    got = json.loads(done.stdout)
    assert got["hidden"] and got["after"]
    x = np.sin(np.arange(500) * 0.05) + np.cos(np.arange(500) * 0.9)
    assert got["y"] == lowpass(x, 50.0, 1e-3).tolist()
