"""Pytest set-up shared by every test folder: the session fixtures of :mod:`fixtures` (the
tests' one fixture module) are registered here, so a test just names them."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# The fast path's "auto" is an input of the suite, not a property of the machine it runs on
# (trainer/precision.py): fp32 unless a test forces bf16 (the `fast_path` fixture, --bf16) or
# the caller sets it (STILLBOX_FAST_PATH=on ./scripts/run_tests.sh; emulated bf16 is slow).
os.environ.setdefault("STILLBOX_FAST_PATH", "off")
if "STILLBOX_CACHE" not in os.environ:
    # the generator's shared texel / mipmap cache (texture_cache.cache_folder): one fresh
    # folder per test session (child processes inherit it), never the user's ~/.cache
    _cache = tempfile.mkdtemp(prefix="stillbox-test-cache-")
    os.environ["STILLBOX_CACHE"] = _cache
    atexit.register(shutil.rmtree, _cache, True)

from fixtures import (  # noqa: E402, F401
    ckpt,
    fake_root,
    fake_rot_root,
    fast_path,
    frames,
    tiny_dataset,
    tiny_root,
)
