"""The tests' one fixture module: the datasets tests run on and the helpers that build them.

Pytest fixtures (session-scoped, registered by conftest.py): ``tiny_dataset`` / ``tiny_root``
(a real ``stillbox-gen generate --preset tiny`` run, pyrender on Mesa's software EGL, so tests
that read it exercise the users' code path), ``fake_root`` / ``fake_rot_root`` (GL-free plane
roots, :func:`write_plane_root`), ``ckpt`` (an untrained DepthNet's bare state dict, the
smallest checkpoint the trainer loads) and ``frames`` (a folder of five 64 px random PNG
frames, what ``infer --images`` reads). Per test: ``fast_path`` (parametrised: the fast path
forced on, then off, through ``STILLBOX_FAST_PATH``; conftest.py sets it off for the rest).

GL-free datasets in the on-disk format of docs/format.md, written through
:mod:`stillbox_gen.dataset.index`'s schema helpers (so the files are what the reader expects):

- :func:`write_plane_root`: every scene looks at a fronto-parallel wall ``z = wall`` (world
  frame) through random-texture JPEG frames; constant velocity (optionally rotating), so each
  frame's planar depth is exact (:func:`plane_depth`);
- :func:`write_box_root`: a camera inside an axis-aligned box whose six walls carry smooth
  procedural textures, ray-cast by :func:`render_box_view` (PNG frames, image and depth exact
  and mutually consistent: the unsupervised method's tests); :func:`write_footage_folder`
  copies a root into the SfMLearner footage layout.

Attack tests (tests/*/test_attack_*.py): a "bed" (:func:`make_bed`) is a small plane root
(4 shards of one 5-frame 64 px scene, train/val/test = 2/1/1) in ``tmp/ds/64`` plus, OUTSIDE
it, the bait a hostile dataset points at: ``tmp/outside.jpg`` (a valid frame),
``tmp/outside.npy`` (a valid depth map) and ``tmp/escaped/`` (a valid shard). The crafts
(:data:`ESCAPES`) make it hostile in one way each; :func:`one_line`, :func:`run`,
:func:`snapshot` check what every bad input must satisfy: its exit code, ONE line on stderr
(no traceback) naming the problem, nothing written outside the command's output, nothing of
the user's deleted.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from stillbox_gen.dataset import index
from stillbox_gen.dataset.index import (
    depth_name,
    image_name,
    scene_entry,
    shard_metadata,
    shard_name,
    split_list_text,
)
from stillbox_gen.world.geometry import (
    intrinsics_from_fov,
    make_transform,
    quat_from_matrix,
    so3_exp,
)

# ----------------------------------------------------------------------------- generated


@pytest.fixture(params=["on", "off"])
def fast_path(request, monkeypatch) -> bool:
    """The fast path (bf16 autocast + channels_last) forced on, then off, whatever the CPU:
    ``STILLBOX_FAST_PATH`` for this test (in-process commands and the subprocesses they
    start). The value is True for on."""
    monkeypatch.setenv("STILLBOX_FAST_PATH", request.param)
    return request.param == "on"


@pytest.fixture(scope="session")
def ckpt(tmp_path_factory) -> Path:
    import torch  # here, not at the top: the generator's tests never pay torch's import

    from trainer.models import DepthNet

    p = tmp_path_factory.mktemp("ck") / "bare.pt"
    torch.save(DepthNet().state_dict(), p)
    return p


@pytest.fixture(scope="session")
def frames(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("frames")
    rng = np.random.default_rng(0)
    for k in range(5):
        Image.fromarray(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(d / f"{k}.png")
    return d



def generate(out: Path, *args: str, renderer: str = "pyrender") -> Path:
    """Run ``stillbox-gen generate`` in-process with ``args``; assert success; return ``out``."""
    from stillbox_gen.cli import main

    rc = main(["generate", "--out", str(out), "--quiet", "--renderer", renderer, *args])
    assert rc == 0, f"generate failed with exit code {rc}"
    return out


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """The ``tiny`` preset, seed 0: 16 scenes, 6 frames, 64 px, rotation on, npy depth."""
    return generate(tmp_path_factory.mktemp("tiny") / "ds", "--preset", "tiny", "--seed", "0")


@pytest.fixture(scope="session")
def tiny_root(tiny_dataset) -> Path:
    """The 64 px resolution root of :func:`tiny_dataset`."""
    return tiny_dataset / "64"


# ----------------------------------------------------------------------------- plane roots


def plane_depth(K: np.ndarray, T_world_cam: np.ndarray, wall: float, size: int) -> np.ndarray:
    """``(H, W) float32`` z-depth of the plane ``z_world = wall`` seen from ``T_world_cam``."""
    u, v = np.meshgrid(np.arange(size, dtype=np.float64), np.arange(size, dtype=np.float64))
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])  # z = 1
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    rz_world = (R @ rays)[2]  # world z-component of each ray (per unit camera z)
    z = (wall - c[2]) / rz_world
    return z.reshape(size, size).astype(np.float32)


def write_plane_root(root: Path, *, shards: tuple[int, int, int] = (2, 1, 1),
                     scenes_per_shard: int = 2, frames: int = 6, size: int = 64,
                     displacements: tuple[float, ...] = (0.1,), angular_speed: float = 0.0,
                     time_step: float = 0.1, wall: float = 20.0, seed: int = 0) -> Path:
    """Write a resolution root with ``shards = (train, val, test)`` shard counts. Scene ``i``
    moves ``displacements[i % len]`` metres per frame mostly along +z; with ``angular_speed``
    (rad/s) > 0 it also rotates about a fixed axis. Returns ``root``."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    K = intrinsics_from_fov(size, size, 90.0)
    names: list[list[str]] = [[], [], []]
    scene_index = 0
    shard_index = 0
    for split, count in enumerate(shards):
        for _ in range(count):
            sname = shard_name(shard_index)
            shard_index += 1
            d = root / sname
            d.mkdir()
            entries = []
            for pos in range(scenes_per_shard):
                disp = displacements[scene_index % len(displacements)]
                direction = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
                velocity = direction * disp / time_step
                axis = np.array([0.0, 1.0, 0.0])
                w = axis * angular_speed
                poses = np.stack([make_transform(so3_exp(k * time_step * w),
                                                 velocity * time_step * k)
                                  for k in range(frames)])
                quats = np.stack([quat_from_matrix(T[:3, :3]) for T in poses])
                for k in range(frames):
                    img = rng.integers(0, 256, size=(size, size, 3), dtype=np.uint8)
                    Image.fromarray(img).save(d / image_name(pos, k, "jpg"), quality=95)
                    np.save(d / depth_name(pos, k, "npy"), plane_depth(K, poses[k], wall, size))
                entries.append(scene_entry(
                    scene_pos=pos, num_frames=frames, image_ext="jpg", depth_ext="npy",
                    velocity=velocity, angular_velocity=w, time_step=time_step, poses=poses,
                    quaternions=quats, intrinsics=K, scene_index=scene_index, seed=seed,
                    scene={}))
                scene_index += 1
            meta = shard_metadata(hfov_deg=90.0, resolution=size, scenes=entries, extra_args={})
            (d / "metadata.json").write_text(json.dumps(meta))
            names[split].append(sname)
    for split, lst in zip(("train", "val", "test"), names, strict=True):
        (root / f"{split}.txt").write_text(split_list_text(lst))
    return root


@pytest.fixture(scope="session")
def fake_root(tmp_path_factory) -> Path:
    """Rotation-free fake root, two speeds (0.1 and 0.05 m/frame), 6 frames, 64 px."""
    return write_plane_root(tmp_path_factory.mktemp("fake") / "64", displacements=(0.1, 0.05))


@pytest.fixture(scope="session")
def fake_rot_root(tmp_path_factory) -> Path:
    """Fake root whose scenes rotate at 0.3 rad/s."""
    return write_plane_root(tmp_path_factory.mktemp("fakerot") / "64", angular_speed=0.3)


# ----------------------------------------------------------------------------- box roots


HALF = 3.0  # box half-size, metres


def _texture(face: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smooth RGB pattern in [0, 1] on a wall, from in-plane coordinates (metres)."""
    rng = np.random.default_rng(100 + face)
    out = np.zeros(a.shape + (3,))
    for c in range(3):
        acc = np.full(a.shape, 0.5)
        for _ in range(3):
            fa, fb = rng.uniform(-1.2, 1.2, size=2)
            acc += rng.uniform(0.05, 0.15) * np.sin(2 * np.pi * (fa * a + fb * b)
                                                    + rng.uniform(0, 2 * np.pi))
        out[..., c] = acc
    return out.clip(0, 1)


def render_box_view(T_world_cam: np.ndarray, K: np.ndarray, W: int, H: int):
    """``(H, W, 3) uint8`` RGB and ``(H, W) float32`` z-depth of the box seen from a camera
    at ``T_world_cam`` (camera inside the box)."""
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    rays_cam = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # z = 1
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = rays_cam @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axes = np.where(d > 0, (HALF - o) / d, (-HALF - o) / d)  # exit distance per axis
    t_axes[d == 0] = np.inf
    axis = np.argmin(t_axes, -1)
    t = np.take_along_axis(t_axes, axis[..., None], -1)[..., 0]
    p = o + t[..., None] * d
    rgb = np.zeros((H, W, 3))
    for ax in range(3):
        for sign in (0, 1):
            m = (axis == ax) & ((d[..., ax] > 0) == bool(sign))
            a, b = [p[..., k][m] for k in range(3) if k != ax]
            rgb[m] = _texture(2 * ax + sign, a, b)
    return (rgb * 255).round().astype(np.uint8), t.astype(np.float32)  # z-depth = t (z=1 rays)


def scene_poses(n: int, speed: float, w: np.ndarray, dt: float, rng: np.random.Generator):
    v = rng.normal(size=3)
    v = v / np.linalg.norm(v) * speed
    return np.stack([make_transform(so3_exp(w * k * dt), v * k * dt) for k in range(n)]), v


def write_box_root(out: Path, n_scenes: int = 4, n_frames: int = 5, size: int = 64,
                    seed: int = 0, rotation: float = 0.3) -> Path:
    """A resolution root: shards of one scene each; shard 0..n-2 train, the last val."""
    out = Path(out)
    K = intrinsics_from_fov(size, size, 90.0)
    shards = []
    for s in range(n_scenes):
        rng = np.random.default_rng([seed, s])
        w = rng.normal(size=3)
        w = w / np.linalg.norm(w) * rotation
        poses, v = scene_poses(n_frames, 1.0, w, 0.1, rng)
        name = index.shard_name(s)
        d = out / name
        d.mkdir(parents=True)
        for k, T in enumerate(poses):
            rgb, depth = render_box_view(T, K, size, size)
            Image.fromarray(rgb).save(d / index.image_name(0, k, "png"))
            np.save(d / index.depth_name(0, k, "npy"), depth)
        entry = index.scene_entry(
            scene_pos=0, num_frames=n_frames, image_ext="png", depth_ext="npy", velocity=v,
            angular_velocity=w, time_step=0.1, poses=poses,
            quaternions=np.stack([quat_from_matrix(T[:3, :3]) for T in poses]), intrinsics=K,
            scene_index=s, seed=seed, scene={"kind": "test-box"})
        meta = index.shard_metadata(hfov_deg=90.0, resolution=size, scenes=[entry], extra_args={})
        (d / index.METADATA_FILE).write_text(index.dumps(meta))
        shards.append(name)
    (out / "train.txt").write_text(index.split_list_text(shards[:-1]))
    (out / "val.txt").write_text(index.split_list_text(shards[-1:]))
    return out


def write_footage_folder(out: Path, root: Path, with_orientation: bool = True) -> Path:
    """Copy a resolution root's scenes into the SfMLearner layout (same frames, K, orientations)."""
    out = Path(out)
    rr = index.open_resolution_root(root)
    for split in ("train", "val"):
        names = []
        for q in rr.sequences(split):
            name = f"scene_{q.shard}"
            d = out / name
            d.mkdir(parents=True)
            for k in range(q.length):
                Image.fromarray(q.load_image(k)).save(d / f"{k:06d}.png")
            np.savetxt(d / "cam.txt", q.intrinsics)
            if with_orientation:
                np.savetxt(d / "orientation.txt",
                           np.stack([quat_from_matrix(T[:3, :3]) for T in q.poses]))
            names.append(name)
        (out / f"{split}.txt").write_text("".join(f"{n}\n" for n in names))
    return out


# ----------------------------------------------------------------------------- attack beds


@dataclass
class Bed:
    tmp: Path
    root: Path  # tmp/ds/64

    @property
    def meta(self) -> Path:
        return self.root / "0000" / "metadata.json"

    def edit_meta(self, fn, shard: str = "0000") -> None:
        path = self.root / shard / "metadata.json"
        meta = json.loads(path.read_text())
        fn(meta)
        path.write_text(json.dumps(meta))

    def add_to_split(self, name: str, split: str = "train") -> None:
        f = self.root / f"{split}.txt"
        f.write_text(f.read_text() + f"{name}\n")


def make_bed(tmp: Path, frames: int = 5) -> Bed:
    root = write_plane_root(tmp / "ds" / "64", shards=(2, 1, 1), scenes_per_shard=1,
                           frames=frames)
    shutil.copy(root / "0000" / "RGB_0000_00.jpg", tmp / "outside.jpg")
    shutil.copy(root / "0000" / "Depth_0000_00.npy", tmp / "outside.npy")
    shutil.copytree(root / "0000", tmp / "escaped")
    return Bed(tmp, root)


# ----------------------------------------------------------------------------- crafts
# Each makes the bed hostile in one way and returns a string the error must mention.


def imgs_dotdot(b: Bed) -> str:
    b.edit_meta(lambda m: m["scenes"][0]["imgs"].__setitem__(1, "../../../outside.jpg"))
    return "../../../outside.jpg"


def imgs_absolute(b: Bed) -> str:
    b.edit_meta(lambda m: m["scenes"][0]["imgs"].__setitem__(0, str(b.tmp / "outside.jpg")))
    return "absolute"


def depth_dotdot(b: Bed) -> str:
    b.edit_meta(lambda m: m["scenes"][0]["depth"].__setitem__(2, "../../../outside.npy"))
    return "../../../outside.npy"


def depth_absolute(b: Bed) -> str:
    b.edit_meta(lambda m: m["scenes"][0]["depth"].__setitem__(0, str(b.tmp / "outside.npy")))
    return "absolute"


def split_dotdot(b: Bed) -> str:
    b.add_to_split("../../escaped")
    return "../../escaped"


def split_absolute(b: Bed) -> str:
    b.add_to_split(str(b.tmp / "escaped"))
    return "absolute"


def symlinked_frame(b: Bed) -> str:
    f = b.root / "0000" / "RGB_0000_01.jpg"
    f.unlink()
    f.symlink_to(b.tmp / "outside.jpg")
    return "outside"


def symlinked_shard(b: Bed) -> str:
    shutil.rmtree(b.root / "0001")
    (b.root / "0001").symlink_to(b.tmp / "escaped")
    return "outside"


def symlinked_metadata(b: Bed) -> str:
    m = b.root / "0000" / "metadata.json"
    shutil.copy(m, b.tmp / "outside_meta.json")
    m.unlink()
    m.symlink_to(b.tmp / "outside_meta.json")
    return "outside"


ESCAPES = [imgs_dotdot, imgs_absolute, depth_dotdot, depth_absolute, split_dotdot,
           split_absolute, symlinked_frame, symlinked_shard, symlinked_metadata]


# ----------------------------------------------------------------------------- assertions


def snapshot(top: Path, skip: tuple[Path, ...] = ()) -> dict[str, str]:
    """Every path under ``top`` (outside ``skip``) -> a digest of its content / link target."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(top):
        d = Path(dirpath)
        if any(d == s or s in d.parents for s in skip):
            dirnames[:] = []
            continue
        for name in dirnames + filenames:
            p = d / name
            if p in skip:
                continue
            if p.is_symlink():
                out[str(p)] = "-> " + os.readlink(p)
            elif p.is_file():
                out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
            else:
                out[str(p)] = "dir"
    return out


def one_line(err: str, rc: int, want_rc: int, *needles: str) -> str:
    """Assert exit code ``want_rc`` and a single stderr line with every needle; return it."""
    lines = err.strip().splitlines()
    assert rc == want_rc, (rc, err)
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def run(main, argv: list[str], capsys) -> tuple[int, str, str]:
    """Run a CLI's ``main`` in-process; ``(exit code, stdout, stderr)``."""
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def dead_pid() -> int:
    """A process id that no process has right now."""
    pid = 4_000_000
    while Path(f"/proc/{pid}").exists():
        pid -= 1
    return pid


def nan_depths(root: Path, shards: tuple[str, ...], everywhere: bool) -> None:
    """Make ground truth invalid in ``shards``: the first row NaN and one pixel inf, or (with
    ``everywhere``) every pixel NaN."""
    for s in shards:
        for f in sorted((root / s).glob("Depth_*.npy")):
            z = np.load(f)
            if everywhere:
                z[:] = np.nan
            else:
                z[0], z[5, 5] = np.nan, np.inf
            np.save(f, z)


@pytest.fixture
def one_torch_thread():
    """One torch thread for the test: with other busy processes on 2 cores, 2 threads ran
    3-11x slower. Modules use it with ``pytestmark = pytest.mark.usefixtures(...)``."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
