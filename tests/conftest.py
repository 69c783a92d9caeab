import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
NUKLEI = SHARED / "data" / "nuklei"


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def nuklei_dir():
    if not (NUKLEI / "README.md").is_file():
        pytest.skip(f"Nuklei reference data not found at {NUKLEI} (../shared/data/nuklei beside the checkout)")
    return NUKLEI
