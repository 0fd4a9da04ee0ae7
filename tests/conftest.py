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
    one_torch_thread,
    tiny_dataset,
    tiny_root,
)

# ----------------------------------------------------------------------------- the gl marker
# Tests that render through OpenGL (EGL or OSMesa) carry the ``gl`` marker, so a machine
# without a GL driver runs the rest with ``-m "not gl"`` (CONTRIBUTING.md, "Markers"). A test
# needs GL when it uses a fixture that generates with the GL renderer, lives in a module whose
# tests render, or is one of the few GL tests in an otherwise GL-free module.

#: Fixtures that generate or render with the GL renderer (a test using one, even through
#: another fixture, needs GL).
GL_FIXTURES = frozenset({"tiny_dataset", "tiny_root", "worlds", "reference", "disk_and_stream"})

#: Test modules (paths under tests/) whose tests render with GL, all or nearly all of them.
GL_MODULES = frozenset({
    "gen/test_depth_raycast.py", "gen/test_determinism.py", "gen/test_doctor.py",
    "gen/test_fast_start.py", "gen/test_fidelity.py", "gen/test_gl_loaded.py",
    "gen/test_render.py", "gen/test_reprojection.py", "gen/test_user_textures.py",
    "trainer/test_study.py",
})

#: Single GL tests in modules that are otherwise GL-free: module path -> test names.
GL_TESTS = {
    "test_progress.py": {"test_eval_infer_verify_export_show_bars_on_a_terminal"},
    "gen/test_card.py": {"test_card_follows_the_options"},
    "gen/test_executors.py": {"test_ray_executor_writes_the_same_bytes_as_local"},
    "gen/test_export.py": {"test_exr_depth_becomes_npy_and_hard_links"},
    "gen/test_export_wds.py": {"test_webdataset_shards_round_trip"},
    "gen/test_splits.py": {"test_generated_lists_hold_whole_splits_of_scenes"},
    "gen/test_verify.py": {"test_reprojection_catches_wrong_poses"},
    "trainer/test_datasets_api.py": {"test_public_names_and_streams"},
}

_TESTS_DIR = os.path.dirname(os.path.abspath(__file__))


def needs_gl(item) -> bool:
    """Whether the collected test ``item`` renders with GL (by the three tables above)."""
    module = os.path.relpath(str(item.path), _TESTS_DIR).replace(os.sep, "/")
    name = getattr(item, "originalname", item.name)
    return (module in GL_MODULES or name in GL_TESTS.get(module, ())
            or not GL_FIXTURES.isdisjoint(getattr(item, "fixturenames", ())))


def pytest_collection_modifyitems(config, items):
    import pytest

    for item in items:
        if needs_gl(item):
            item.add_marker(pytest.mark.gl)
