"""Known answers: what the CPU side of generation produces for fixed seeds, as sha256 digests
taken from the code before its speed work (so a faster sampler, draw builder, writer or
metadata path that changes one bit fails here), and the writer's batched paths against its
one-file reference encoders.

The digests cover the scene description (its JSON, so every float's repr), the motion's
arrays, what the renderer is given (the material draws' float32 rows and keys, or the matte
scenes' merged meshes) and, through ``generate_shard`` with the GL-free fake renderer, every
``metadata.json`` and ``.npy`` file of a shard (depth, flow, normals). Image files (JPEG, PNG)
are left out of the digests: their bytes belong to the codec libraries' versions; the writer
tests below check them against the encoders instead. If a change is MEANT to alter scenes,
bump the format version and recompute these digests with it. The digests are per numpy build,
CPU feature set and C library (:func:`_environment`): floats' last bits depend on them.
"""

from __future__ import annotations

import hashlib
import io
import platform
from pathlib import Path

import numpy as np
import pytest

from stillbox_gen import pipeline
from stillbox_gen.core.presets import preset_config
from stillbox_gen.dataset import extras, index
from stillbox_gen.dataset import writer as W
from stillbox_gen.gl.fake import FakeRenderer
from stillbox_gen.world.textures import TextureBank

CONFIGS = {
    "stillbox": ("stillbox", {}),
    "stillbox-rot": ("stillbox-rot", {"seed": 3}),
    "matte": ("stillbox", {"materials.mode": "matte", "seed": 5}),
    "tiny-all-kinds": ("tiny", {"scene.primitive_kinds": ("cube", "sphere", "cone", "torus",
                                                         "cylinder"),
                                "scene.num_primitives_range": (0, 30), "seed": 11}),
}

SCENES = 12


def _environment() -> str:
    """What the digests depend on beside the code: numpy's build and the CPU features its
    float64 loops dispatch on (with AVX512_SKX, numpy's sin / cos / power are SVML's, whose
    last bits differ from the C library's), and the C library (its libm otherwise)."""
    features = np._core._multiarray_umath.__cpu_features__
    libc = " ".join(platform.libc_ver())
    return (f"numpy {np.__version__}, {platform.machine()}, {libc}, "
            f"avx512_skx={bool(features.get('AVX512_SKX'))}")


# Per environment: _scene_digest of scenes 0..SCENES-1 per config, and the shard digest; both
# computed with the code of commit 2791de3 (before the per-scene speed work, which changed no
# bit of them). Another environment gives other bits, for main as much as for any branch: add
# its line from a checkout of that commit (this file's digest helpers run unchanged there).
KNOWN = {
    "numpy 2.4.6, x86_64, glibc 2.36, avx512_skx=False": {
        "stillbox": "ff03cb5cd298264127bb6ddd53962763e5e45ac448a723e5cfa75ec24f282f81",
        "stillbox-rot": "436d0047262aac5916d82c4eaf2a330f0ebcd23fc6de854dcedd48c71e792511",
        "matte": "1562e82dd58200e0804a2520848197188df7e03dfbdb33425148bd5a9e361099",
        "tiny-all-kinds": "0001b18229e31f5e6ae3e48fb0aabe1f1a4a774046a2c95beb3d0bb4e142dd70",
        # sha256 of the metadata.json and .npy files of shard 0 (fake renderer, _shard_config)
        "shard": "b47d42ac250335f0279e690e982a2c2cbbd3d2d2f550f454319eb7051e7e18b9",
    },
}


def _known(key: str) -> str:
    env = _environment()
    if env not in KNOWN:
        pytest.skip(f"no known answers recorded for {env!r} (only for {sorted(KNOWN)}): "
                    "the batch and writer tests below still compare the fast paths")
    return KNOWN[env][key]


def _cfg(name: str):
    preset, over = CONFIGS[name]
    return preset_config(preset).override(over).validate()


def _scene_digest(cfg, n: int, bank) -> str:
    h = hashlib.sha256()
    for i in range(n):
        spec = pipeline.build_scene(cfg, i, bank)
        h.update(index.dumps(spec.scene.to_dict()).encode())
        m = spec.motion
        for a in (m.velocity, m.angular_velocity, m.poses(), m.quaternions()):
            h.update(np.ascontiguousarray(a, np.float64).tobytes())
        geometry = pipeline.scene_geometry(cfg, spec)
        if isinstance(geometry, dict):  # matte: merged world-frame meshes per texture
            for tid, mesh in geometry.items():
                h.update(tid.encode())
                for a in (mesh.positions, mesh.normals, mesh.uv, mesh.faces, mesh.light):
                    if a is not None:
                        h.update(np.ascontiguousarray(a).tobytes())
            continue
        for d in geometry.draws:
            h.update(repr((d.template, d.texture, d.first, d.count, d.object_id)).encode())
            h.update(np.ascontiguousarray(d.object, np.float32).tobytes())
            h.update(np.ascontiguousarray(d.material, np.float32).tobytes())
        sh = geometry.shading
        for a in (sh.light_dirs, sh.light_shares, sh.env_origin):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr((sh.ambient, sh.exposure, sh.env_size,
                       geometry.environment is None)).encode())
    return h.hexdigest()


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_sampled_scenes_and_draws_are_the_known_ones(name):
    assert _scene_digest(_cfg(name), SCENES, TextureBank.bundled()) == _known(name)


def _shard_config():
    return preset_config("stillbox").override({
        "num_scenes": 3, "seed": 21, "trajectory.num_frames": 4, "render.resolutions": (32,),
        "output.scenes_per_shard": 3, "output.split_fractions": (1.0, 0.0, 0.0),
        "output.outputs": ("flow", "normals", "instances")}).validate()


def test_shard_metadata_and_arrays_are_the_known_ones(tmp_path):
    cfg = _shard_config()
    pipeline.generate_shard(cfg, 0, (32,), tmp_path, FakeRenderer(), TextureBank.bundled())
    shard = tmp_path / "32" / "0000"
    files = sorted(p for p in shard.iterdir() if p.suffix in (".json", ".npy"))
    assert len(files) == 1 + 3 * (4 + 3 + 4)  # metadata; depth, flow, normals per scene
    h = hashlib.sha256()
    for p in files:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    assert h.hexdigest() == _known("shard")


def test_write_frames_is_write_frame_per_frame(tmp_path):
    """A scene's frames in one call: the files and byte count of one call per frame."""
    cfg = preset_config("stillbox")
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    depth = rng.uniform(1, 90, (3, 32, 32)).astype(np.float32)
    a = W.ShardWriter(tmp_path / "a", 32, "0000", cfg.output)
    b = W.ShardWriter(tmp_path / "b", 32, "0000", cfg.output)
    a.write_frames(2, rgb, depth)
    for k in range(3):
        b.write_frame(2, k, rgb[k], depth[k])
    names = sorted(p.name for p in a.stage_dir.iterdir())
    assert names == sorted(p.name for p in b.stage_dir.iterdir()) and len(names) == 6
    for n in names:
        assert (a.stage_dir / n).read_bytes() == (b.stage_dir / n).read_bytes()
    assert a.bytes_written == b.bytes_written
    buf = io.BytesIO()
    np.save(buf, depth[1], allow_pickle=False)
    assert (a.stage_dir / "Depth_0002_01.npy").read_bytes() == buf.getvalue()
    assert (a.stage_dir / "RGB_0002_02.jpg").read_bytes() == W.encode_image(rgb[2], cfg.output)


@pytest.mark.parametrize("output,array", [
    ("flow", np.random.default_rng(2).normal(size=(16, 24, 2))),  # float64 in: stored float32
    ("normals", np.random.default_rng(3).normal(size=(16, 24, 3)).astype(np.float32)),
    ("instances", np.random.default_rng(4).integers(0, 70, (16, 24)).astype(np.uint16)),
])
def test_write_extra_files_are_extras_encode_bytes(tmp_path, output, array):
    w = W.ShardWriter(tmp_path, 32, "0000", preset_config("stillbox").output)
    w.write_extra(output, 1, 2, array)
    data = (Path(w.stage_dir) / extras.file_name(output, 1, 2)).read_bytes()
    assert data == extras.encode(output, array)
    assert w.bytes_written == len(data)


@pytest.mark.parametrize("preset,over", [
    ("stillbox", {}),
    ("stillbox-rot", {"scene.primitive_kinds": ("cube", "sphere", "cone", "torus", "cylinder"),
                      "seed": 4}),
    # a small box kept far from the path: some scenes fail to place a primitive in the 40
    # tries (three rounds of candidates), the others place theirs in one to three rounds
    ("stillbox", {"scene.box_extent_range": (20.0, 40.0), "scene.camera_margin": 9.0,
                  "scene.max_tries": 40, "seed": 11}),
])
def test_scenes_sampled_in_a_batch_are_the_scenes_sampled_alone(preset, over):
    """build_scenes (generate_shard's batches) gives each scene, or its error, exactly as
    build_scene does, whatever the batch holds."""
    cfg = preset_config(preset).override(over).validate()
    bank = TextureBank.bundled()
    indices = [5, 0, 17, 3, 9, 12, 1, 30, 22, 8, 2, 14]
    batch = pipeline.build_scenes(cfg, indices, bank)
    errors = 0
    for i, got in zip(indices, batch, strict=True):
        try:
            want = pipeline.build_scene(cfg, i, bank)
        except Exception as e:  # noqa: BLE001 - the batch must hold the same error
            assert type(got) is type(e) and str(got) == str(e)
            errors += 1
            continue
        assert got.scene_index == i
        assert index.dumps(got.scene.to_dict()) == index.dumps(want.scene.to_dict())
        assert got.motion.poses().tobytes() == want.motion.poses().tobytes()
    if "scene.camera_margin" in over:
        assert 0 < errors < len(indices)  # the case it is there for
