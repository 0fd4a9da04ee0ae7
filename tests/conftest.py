"""Pytest set-up shared by every test folder: the session fixtures of :mod:`fixtures` (the
tests' one fixture module) are registered here, so a test just names them."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from fixtures import fake_root, fake_rot_root, tiny_dataset, tiny_root  # noqa: E402, F401
