"""The start-up path (docs/rendering.md, "Start-up, texel cache, JPEG encoder"): the ctypes GL side
renders the bytes pyrender's context gives, a worker never imports pyrender / trimesh / scipy /
PyOpenGL, and the on-disk texel cache returns what the bank makes (rebuilt when missing or corrupt,
keyed by the source's content)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from stillbox_gen import FORMAT_VERSION, pipeline
from stillbox_gen.core.presets import preset_config
from stillbox_gen.factories import make_renderer
from stillbox_gen.gl import api as gl_api
from stillbox_gen.gl.renderer import _prepare_platform, select_backend
from stillbox_gen.world.geometry import intrinsics_from_fov
from stillbox_gen.world.meshes import scene_meshes
from stillbox_gen.world.texture_cache import HEADER
from stillbox_gen.world.textures import TextureBank

ROOT = Path(__file__).resolve().parents[2]


def test_gl_constants_are_pyopengls():
    backend = select_backend()
    if backend != "egl":
        pytest.skip("EGL not the platform of this process")
    _prepare_platform(backend, None)
    import OpenGL.EGL as E
    import OpenGL.GL as G

    names = [n for n in dir(gl_api) if n.startswith(("GL_", "EGL_"))]
    assert len(names) > 50
    for n in names:
        ref = getattr(G if n.startswith("GL_") else E, n, None)
        if ref is not None:
            assert int(ref) == getattr(gl_api, n), n


def _scene(res: int):
    cfg = preset_config("stillbox").override({"render.resolutions": (res,),
                                               "trajectory.num_frames": 3})
    bank = TextureBank.bundled()
    spec = pipeline.build_scene(cfg, 1, bank)
    return cfg, bank, scene_meshes(spec.scene), spec.motion.poses()


def test_direct_context_renders_pyrenders_bytes(monkeypatch):
    """The same frames (rgb and depth, bit for bit) whether the context and texture upload are
    ours or pyrender's (the fallback)."""
    cfg, bank, meshes, poses = _scene(64)
    K = intrinsics_from_fov(64, 64, cfg.render.hfov_deg)
    out = {}
    for path in ("direct", "pyrender"):
        monkeypatch.setenv("STILLBOX_GL_CONTEXT", path)
        r = make_renderer("gl", cfg, bank)
        out[path] = r.render_sequence(meshes, poses, K, 64, 64)
        assert r._gl._platform.path == path
        r.close()
    assert out["direct"][0].std() > 5  # textured, not blank
    for a, b in zip(out["direct"], out["pyrender"], strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_generating_process_imports_no_pyrender(tmp_path):
    """A one-scene run in a fresh process reaches its frames without pyrender, trimesh, scipy,
    networkx or PyOpenGL (they cost seconds of CPU per process)."""
    code = textwrap.dedent(f"""
        import json, sys
        from stillbox_gen.cli import main
        try:
            main(["generate", "--preset", "stillbox", "--scenes", "1", "--frames", "2",
                  "--set", "output.split_fractions=1,0,0", "--out", {str(tmp_path / "d")!r},
                  "--quiet"])
        except SystemExit as e:
            assert not e.code, e.code
        heavy = ("pyrender", "trimesh", "scipy", "networkx", "OpenGL")
        print(json.dumps(sorted(m for m in heavy if m in sys.modules)))
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1]) == []
    assert (tmp_path / "d" / "64" / "0000" / "metadata.json").is_file()


def test_texture_cache_roundtrip_corruption_and_keys(tmp_path):
    plain = TextureBank.bundled()
    ids = [plain.ids[0], "proc:cells:0"]  # a photo and a procedural texture
    cached = TextureBank.bundled(cache_dir=tmp_path)
    for tid in ids:
        np.testing.assert_array_equal(cached.get(tid), plain.get(tid))  # built and written
    files = sorted(tmp_path.glob("*.tex"))
    assert len(files) == 2 and all(f.stat().st_size == 256 * 256 * 3 + HEADER for f in files)
    again = TextureBank.bundled(cache_dir=tmp_path)
    for tid in ids:
        np.testing.assert_array_equal(again.get(tid), plain.get(tid))  # read back
    # a corrupt file (one flipped byte) and a truncated one are rebuilt, not trusted
    raw = bytearray(files[0].read_bytes())
    raw[1000] ^= 0xFF
    files[0].write_bytes(bytes(raw))
    files[1].write_bytes(files[1].read_bytes()[:500])
    third = TextureBank.bundled(cache_dir=tmp_path)
    for tid in ids:
        np.testing.assert_array_equal(third.get(tid), plain.get(tid))
    assert all(f.stat().st_size == 256 * 256 * 3 + HEADER for f in files)  # rewritten whole
    # a poisoned entry under the right key would be served: so the key must follow the source
    from stillbox_gen.world.texture_cache import cache_key

    assert cache_key("user:a.png", 256, b"one") != cache_key("user:a.png", 256, b"two")
    assert cache_key("proc:cells:0", 256, None) != cache_key("proc:cells:0", 128, None)


def test_cache_folder_is_shared_per_user_and_falls_back_to_the_dataset(tmp_path):
    from stillbox_gen.world.texture_cache import cache_folder, user_cache_folder

    state = tmp_path / "ds" / ".stillbox"
    assert user_cache_folder({"STILLBOX_CACHE": str(tmp_path / "c")}) == tmp_path / "c" / "textures"
    assert user_cache_folder({"XDG_CACHE_HOME": "/x"}) == Path("/x/stillbox/textures")
    assert user_cache_folder({"HOME": "/h"}) == Path("/h/.cache/stillbox/textures")
    assert user_cache_folder({"STILLBOX_CACHE": "off", "HOME": "/h"}) is None
    assert user_cache_folder({}) is None
    shared = cache_folder(state, {"STILLBOX_CACHE": str(tmp_path / "c")})
    assert shared == tmp_path / "c" / "textures" and shared.is_dir()  # created
    assert cache_folder(state, {"STILLBOX_CACHE": "off"}) == state / "textures"
    assert cache_folder(None, {"STILLBOX_CACHE": "off"}) is None  # a stream: no cache
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")  # a user cache that cannot be created: the dataset's
    assert cache_folder(state, {"STILLBOX_CACHE": str(blocker)}) == state / "textures"


def test_a_run_fills_the_shared_cache_and_the_next_run_reads_it(tmp_path):
    cache = tmp_path / "cache"
    env = {**os.environ, "STILLBOX_CACHE": str(cache)}
    cmd = [sys.executable, "-m", "stillbox_gen", "generate", "--preset", "tiny", "--scenes", "1",
           "--set", "output.split_fractions=1,0,0", "--quiet"]
    subprocess.run([*cmd, "--out", str(tmp_path / "a")], env=env, check=True)
    entries = {f.name: f.stat().st_mtime_ns for f in (cache / "textures").glob("*.tex")}
    assert entries and not (tmp_path / "a" / ".stillbox" / "textures").exists()
    subprocess.run([*cmd, "--out", str(tmp_path / "b")], env=env, check=True)
    after = {f.name: f.stat().st_mtime_ns for f in (cache / "textures").glob("*.tex")}
    assert after == entries  # read, not rewritten
    for a in sorted((tmp_path / "a").rglob("*.jpg")):  # and the frames are the same bytes
        assert a.read_bytes() == (tmp_path / "b" / a.relative_to(tmp_path / "a")).read_bytes()


def test_a_pillow_run_is_not_resumed_with_another_encoder(tmp_path):
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "stillbox_gen", "generate", "--preset", "tiny", "--scenes", "2",
           "--set", "output.split_fractions=1,0,0", "--renderer", "fake", "--quiet",
           "--out", str(out)]
    subprocess.run([*cmd, "--jpeg-encoder", "pillow"], check=True)  # a format-2 style run
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    res = subprocess.run(cmd, capture_output=True, text=True)  # the default is simplejpeg
    assert res.returncode == 2 and "output.jpeg_encoder" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before  # nothing touched
    info = json.loads((out / "dataset.json").read_text())
    assert info["format_version"] == FORMAT_VERSION  # the version this code writes (4)
    assert info["config"]["output"]["jpeg_encoder"] == "pillow"


def test_user_photo_edit_is_a_new_cache_entry(tmp_path):
    from PIL import Image

    photos, cache = tmp_path / "photos", tmp_path / "cache"
    photos.mkdir()
    Image.new("RGB", (40, 40), (200, 10, 10)).save(photos / "a.png")
    first = TextureBank.from_dir(photos, num_procedural=0, size=16, cache_dir=cache).get(
        "user:a.png")
    Image.new("RGB", (40, 40), (10, 200, 10)).save(photos / "a.png")  # same name, new content
    second = TextureBank.from_dir(photos, num_procedural=0, size=16, cache_dir=cache).get(
        "user:a.png")
    assert first[0, 0].tolist() == [200, 10, 10] and second[0, 0].tolist() == [10, 200, 10]
    assert len(list(cache.glob("*.tex"))) == 2


def test_jpeg_encoders_deterministic_close_and_validated(monkeypatch):
    import importlib.util
    import io

    from PIL import Image

    from stillbox_gen.core.config import ConfigError, GeneratorConfig, OutputConfig
    from stillbox_gen.dataset.writer import encode_image, npy_bytes_header

    rng = np.random.default_rng(0)
    rgb = (rng.random((64, 64, 3)) * 40 + np.linspace(0, 200, 64)[:, None, None]).astype(np.uint8)
    assert OutputConfig().jpeg_encoder == "simplejpeg"  # the default since format 3
    pillow = OutputConfig(jpeg_encoder="pillow")
    pil = encode_image(rgb, pillow)
    assert pil == encode_image(rgb.copy(), pillow)
    a, b = encode_image(rgb, OutputConfig()), encode_image(rgb.copy(), OutputConfig())
    assert a == b and a != pil  # deterministic, and another encoder's bytes
    err = [np.abs(np.asarray(Image.open(io.BytesIO(x)), np.float64) - rgb).mean()
           for x in (a, pil)]  # same settings: as faithful (7.7 levels on this noise)
    assert abs(err[0] - err[1]) < 0.05 * err[1] and abs(len(a) - len(pil)) < 0.02 * len(pil)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ConfigError, match="pip install simplejpeg, or choose .*pillow"):
        GeneratorConfig().validate()  # the default needs it
    GeneratorConfig().override({"output.jpeg_encoder": "pillow"}).validate()  # Pillow does not
    with pytest.raises(ConfigError, match="jpeg_encoder"):
        GeneratorConfig().override({"output.jpeg_encoder": "turbo"}).validate()
    depth = rng.random((7, 5)).astype(np.float32)
    buf = io.BytesIO()
    np.save(buf, depth, allow_pickle=False)
    assert buf.getvalue() == npy_bytes_header(depth.shape) + depth.tobytes()


def test_cached_mipmaps_render_the_same_bytes(tmp_path, monkeypatch):
    """The driver's mipmap chains, read back once and re-uploaded level by level by a later
    context, sample to the same frames as glGenerateMipmap; a corrupt chain is regenerated."""
    cfg, bank, meshes, poses = _scene(64)
    K = intrinsics_from_fov(64, 64, cfg.render.hfov_deg)
    frames, generated = [], []
    for cache in (None, tmp_path, tmp_path, tmp_path):  # none, cold, warm, after corruption
        r = make_renderer("gl", cfg, bank, cache_dir=cache)
        r._context()
        from stillbox_gen.gl import context as render_gl  # the platform is set now

        real = render_gl.gl.glGenerateMipmap
        calls = []
        monkeypatch.setattr(render_gl.gl, "glGenerateMipmap",
                            lambda target, real=real, calls=calls: (calls.append(1), real(target)))
        frames.append(r.render_sequence(meshes, poses, K, 64, 64))
        monkeypatch.undo()
        generated.append(len(calls))
        r.close()
        chains = sorted(tmp_path.glob("*.tex"))
        if len(frames) == 3:  # corrupt one chain for the last round
            raw = bytearray(chains[0].read_bytes())
            raw[7] ^= 1
            chains[0].write_bytes(bytes(raw))
    assert generated == [len(meshes), len(meshes), 0, 1]
    assert len(chains) == len(meshes)
    for f in frames[1:]:
        for a, b in zip(frames[0], f, strict=True):
            np.testing.assert_array_equal(a, b)


def test_shard_writer_files_are_encode_image_and_np_save_bytes(tmp_path, monkeypatch):
    """write_frame writes with plain os calls (writev): the files hold exactly the encoder's
    bytes and np.save's, also when the kernel takes the data in short pieces."""
    import io

    from stillbox_gen.dataset import writer as W

    cfg = preset_config("stillbox")
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    depth = rng.uniform(1, 90, (64, 64)).astype(np.float32)
    real = W.os.writev
    monkeypatch.setattr(W.os, "writev", lambda fd, bufs: real(fd, [bytes(bufs[0])[:1000]]))
    w = W.ShardWriter(tmp_path, 64, "0000", cfg.output)
    w.write_frame(3, 7, rgb, depth)
    buf = io.BytesIO()
    np.save(buf, depth, allow_pickle=False)
    assert (w.stage_dir / "Depth_0003_07.npy").read_bytes() == buf.getvalue()
    assert (w.stage_dir / "RGB_0003_07.jpg").read_bytes() == W.encode_image(rgb, cfg.output)
    assert w.bytes_written == len(buf.getvalue()) + len(W.encode_image(rgb, cfg.output))
