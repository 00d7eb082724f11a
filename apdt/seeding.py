"""All randomness derives from (seed, role), so runs are reproducible and mutually independent."""

from __future__ import annotations

import hashlib
import random

import numpy as np


def derive_seed(seed: int, role: str) -> int:
    """A 31-bit seed for one role ('env:target', 'policy', ...) of one run seed."""
    digest = hashlib.blake2b(f"{int(seed)}/{role}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") % (2**31 - 1)


def rng(seed: int, role: str) -> np.random.Generator:
    return np.random.default_rng(derive_seed(seed, role))


def seed_everything(seed: int) -> None:
    """Seed the global generators that third-party code may use (python, numpy, torch if loaded)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].manual_seed(seed)
