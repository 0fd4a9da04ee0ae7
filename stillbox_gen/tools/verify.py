"""``stillbox-gen verify DIR``: is a dataset intact and consistent? One line per problem.

DIR is a dataset folder (``dataset.json`` + resolution roots) or a single resolution root (ours
or the original Still Box). Checks, per resolution root:

- split lists: every line (the last too) ends with ``\\n``, no blank/CR lines, no name twice,
  every listed shard exists; with ``dataset.json``, the lists equal its ``splits``;
- the root holds only the split lists and shard folders; every shard folder is listed (an
  orphan is silently read by no-one, or by the original loaders if listed later) and has a
  ``metadata.json``;
- containment (:mod:`safepath`): every listed shard and every file name resolves inside its
  resolution root / shard, symlinks followed; a name that leaves it is a problem, never read;
- per shard: ``metadata.json`` is well-formed (:mod:`schema`: types, shapes, finite numbers,
  ``args.fov``, ``args.resolution`` = [W, H], ``scenes``); per scene ``imgs``/``depth`` of
  ``length`` entries; every file exists, and no unlisted file sits beside them; images decode
  fully to ``(H, W, 3) uint8``; depth decodes to ``(H, W) float32``, finite and > 0; pose 0 =
  identity, ``intrinsics`` = the FOV's K; the extra outputs' files (``flow``, ``normals``,
  ``instances``: :mod:`verify_extras`), flow recomputed from the stored depth and poses;
- ``reproject`` > 0: on that many scenes (spread evenly), the last frame is warped into the
  first (the middle two frames when those overlap too little) with the stored depth, relative
  pose and K (numpy, bilinear); the photometric error must be the lowest among the stored pose
  and typical mistakes (no motion, rotation only, translation halved / doubled / reversed,
  rotation inverted): wrong poses, depth units or pose conventions fail this. A mistake that
  moves the warped pixels by under a pixel on average cannot show in the images (far scenes at
  64 px have sub-pixel parallax) and is not compared; a scene with no comparable mistake is
  not counted as reprojected.

Exit codes (CLI): 0 intact, 1 problems (listed on stdout, ``<file>: <problem>``), 2 bad input.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.safepath import check_name, is_inside
from ..dataset import schema
from ..dataset.index import DATASET_FILE, METADATA_FILE, SPLITS, DatasetError, check_format
from .reproject import reprojection
from .verify_extras import check_scene_extras

#: the stored pose's warp error may exceed the best wrong alternative's by this factor at most
#: (tiny preset, 64 px: correct poses 0.3-0.98 of the best alternative, corrupted ones >= 1.5;
#: at 0.1 m/frame and 64 px, "half the translation" differs by well under a pixel)
REPROJECT_TOLERANCE = 1.1


@dataclass
class VerifyReport:
    problems: list[str] = field(default_factory=list)
    shards: int = 0
    scenes: int = 0
    frames: int = 0
    # (scene, stored pose's warp error, best alternative's error)
    reprojected: list[tuple[str, float, float]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def line(self) -> str:
        state = "OK" if self.ok else f"{len(self.problems)} problem(s)"
        rep = f", {len(self.reprojected)} scenes reprojected" if self.reprojected else ""
        return (f"verified {self.shards} shards, {self.scenes} scenes, {self.frames} frames"
                f"{rep}: {state}")


def resolution_roots(path: Path) -> tuple[list[Path], dict | None]:
    """The roots to check and the dataset.json content (None for a bare root)."""
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"not a directory: {path}")
    if (path / DATASET_FILE).is_file():
        try:
            info = json.loads((path / DATASET_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as e:
            raise DatasetError(f"{path / DATASET_FILE}: malformed ({_line(e)})") from None
        problems = schema.dataset_info_problems(info, str(path / DATASET_FILE))
        if problems:
            raise DatasetError(problems[0])
        check_format(info, path / DATASET_FILE)  # a newer, unknown version: refuse, exit 2
        return [path / str(r) for r in info["resolutions"]], info
    if any((path / f"{s}.txt").is_file() for s in SPLITS):
        return [path], None
    raise DatasetError(f"{path} is neither a dataset (no {DATASET_FILE}) nor a resolution root "
                       "(no train.txt/val.txt/test.txt)")


def verify(path: str | Path, *, reproject: int = 0, workers: int = 1) -> VerifyReport:
    """Check the dataset or resolution root at ``path`` (raises DatasetError if it is neither)."""
    roots, info = resolution_roots(Path(path))
    rep = VerifyReport()
    jobs: list[tuple[str, str, int]] = []  # (root, shard, scenes to reproject)
    for root in roots:
        if not root.is_dir():
            rep.problems.append(f"{root}: resolution root listed in {DATASET_FILE} is missing")
            continue
        if not is_inside(root, path):
            rep.problems.append(f"{root}: resolves outside {path} (symlink leaving the dataset)")
            continue
        shards = _check_root(root, info, rep.problems)
        for shard in shards:
            jobs.append((str(root), shard, 0))
    if reproject > 0 and jobs:  # spread the scenes over the shards, evenly
        picks = np.linspace(0, len(jobs), num=reproject, endpoint=False).astype(int)
        for i in picks:
            jobs[i] = (jobs[i][0], jobs[i][1], jobs[i][2] + 1)
    results = _map(_check_shard, jobs, workers)
    for problems, n_scenes, n_frames, reproj in results:
        rep.problems += problems
        rep.shards += 1
        rep.scenes += n_scenes
        rep.frames += n_frames
        rep.reprojected += reproj
    if info is not None:
        _check_counts(Path(path), roots, info, results, rep.problems)
    return rep


def _map(fn, jobs, workers: int):
    """``[fn(*job)]`` in order, with a progress bar (on a terminal) over the shards."""
    from ..core.progress import bar

    if workers <= 1 or len(jobs) < 4:
        return [fn(*j) for j in bar(jobs, desc="verify", unit="shard")]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        return list(bar(pool.map(fn, *zip(*jobs, strict=True), chunksize=4), total=len(jobs),
                        desc="verify", unit="shard"))


# ----------------------------------------------------------------------------- root level


def _check_root(root: Path, info: dict | None, problems: list[str]) -> list[str]:
    """Split lists and folder layout; returns the shard names that exist and are listed."""
    listed: dict[str, str] = {}
    for s in SPLITS:
        f = root / f"{s}.txt"
        if not f.is_file():
            if info is not None:
                problems.append(f"{f}: missing split list")
            continue
        raw = f.read_bytes()
        if raw and not raw.endswith(b"\n"):
            problems.append(f"{f}: last line is not newline-terminated (the original loaders "
                            "drop its last character)")
        if b"\r" in raw:
            problems.append(f"{f}: contains CR characters")
        if not is_inside(f, root):
            problems.append(f"{f}: resolves outside {root} (symlink leaving the dataset)")
            continue
        lines = raw.decode("utf-8", "replace").split("\n") if raw else []
        if raw.endswith(b"\n"):
            lines = lines[:-1]
        for n, line in enumerate(lines, 1):
            name = line.strip()
            if not name:
                problems.append(f"{f}: line {n} is blank")
            elif name in listed:
                problems.append(f"{f}: shard {name} already listed in {listed[name]}.txt")
            elif (why := _escape(root, name, f"{f} line {n}")) is not None:
                problems.append(why)
            else:
                listed[name] = s
                if not (root / name).is_dir():
                    problems.append(f"{root / name}: listed in {s}.txt but missing")
        if info is not None:
            want = info.get("splits", {}).get(root.name, {}).get(s)
            have = [n for n, sp in listed.items() if sp == s]
            if want is not None and want != have:
                problems.append(f"{f}: differs from {DATASET_FILE} splits[{root.name}][{s}]")
    split_files = {f"{s}.txt" for s in SPLITS}
    for child in sorted(root.iterdir()):
        if child.is_dir():
            if child.name not in listed:
                problems.append(f"{child}: orphan folder, in no split list")
            elif not (child / METADATA_FILE).is_file():
                problems.append(f"{child}: no {METADATA_FILE} (partial shard?)")
        elif child.name not in split_files:
            problems.append(f"{child}: unexpected file in a resolution root")
    return [n for n in listed if (root / n / METADATA_FILE).is_file()]


def _escape(base: Path, name: str, what: str) -> str | None:
    """Why ``name`` does not stay inside ``base`` (lexically or once resolved), else None."""
    try:
        check_name(name, what, base)
    except ValueError as e:
        return str(e)
    if not is_inside(base / name, base):
        return f"{what}: {base / name} resolves outside {base} (symlink leaving the dataset)"
    return None


def _line(e: BaseException) -> str:
    """An exception as one short line (decoder messages may span several)."""
    text = str(e).strip()
    return f"{type(e).__name__}: {text.splitlines()[0] if text else ''}"


def _check_counts(path: Path, roots, info: dict, results, problems: list[str]) -> None:
    counts = info.get("counts", {})
    for root in roots:
        want = counts.get(root.name)
        if want is None or not root.is_dir() or not is_inside(root, path):
            continue
        shards = [d for d in root.iterdir() if d.is_dir()]
        if want.get("shards") is not None and len(shards) != want["shards"]:
            problems.append(f"{root}: {len(shards)} shard folders, {DATASET_FILE} says "
                            f"{want['shards']}")
    total = sum(c.get("scenes", 0) for c in counts.values())
    found = sum(r[1] for r in results)
    if counts and total != found:
        problems.append(f"{path / DATASET_FILE}: counts say {total} scenes, found {found}")


# ----------------------------------------------------------------------------- shard level


def _check_shard(root: str, shard: str, reproject: int):
    """-> (problems, scenes, frames, [(scene label, warp error, no-warp error)])."""
    d = Path(root) / shard
    problems: list[str] = []
    meta_path = d / METADATA_FILE
    if not is_inside(meta_path, root):
        return [f"{meta_path}: resolves outside {root} (symlink leaving the dataset)"], 0, 0, []
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as e:
        return [f"{meta_path}: unreadable metadata ({_line(e)})"], 0, 0, []
    bad = schema.metadata_problems(meta, str(meta_path), strict=True)
    if bad:
        return bad, 0, 0, []
    scenes, fov = meta["scenes"], float(meta["args"]["fov"])
    W, H = meta["args"]["resolution"]
    seen = {METADATA_FILE}
    frames = 0
    good: list[tuple[int, dict]] = []
    for pos, e in enumerate(scenes):
        label = f"{meta_path} scene {pos}"
        bad = schema.scene_problems(e, label, str(d))
        if bad:
            problems += bad
            continue
        imgs, depths = e["imgs"], e["depth"]
        n = e.get("length", len(imgs))
        if not (len(imgs) == len(depths) == n):
            problems.append(f"{label}: {len(imgs)} imgs, {len(depths)} depth, length {n}")
        ok = _check_geometry(label, e, len(imgs), W, H, fov, problems)
        for name in imgs:
            seen.add(name)
            ok &= _check_file(d, name, label, _check_image, W, H, problems)
        for name in depths:
            seen.add(name)
            ok &= _check_file(d, name, label, _check_depth, W, H, problems)
        seen |= check_scene_extras(d, e, label, W, H, problems)
        frames += len(imgs)
        if ok and len(imgs) >= 2:
            good.append((pos, e))
    for p in sorted(d.iterdir()):
        if p.name not in seen:
            problems.append(f"{p}: not listed in {METADATA_FILE}")
    reproj = []
    picks = np.linspace(0, len(good), num=min(reproject, len(good)), endpoint=False).astype(int)
    for pos, e in (good[i] for i in picks):
        r = reprojection(d, e, W, H, fov)
        if r is None:
            continue
        stored, alt, alt_name, (i, j) = r
        reproj.append((f"{shard}/{pos}", stored, alt))
        if stored > REPROJECT_TOLERANCE * alt:
            problems.append(f"{meta_path} scene {pos}: reprojection check failed: the stored "
                            f"pose warps frame {j} into frame {i} worse (error {stored:.4f}) "
                            f"than {alt_name} ({alt:.4f}): poses, K or depth wrong")
    return problems, len(scenes), frames, reproj


def _check_file(d: Path, name: str, label: str, check, W: int, H: int, problems) -> bool:
    """Containment first (a file outside the shard is never opened), then ``check``."""
    if not is_inside(d / name, d):
        problems.append(f"{label}: {d / name} resolves outside {d} (symlink leaving the "
                        "dataset)")
        return False
    return check(d / name, W, H, problems)


def _check_geometry(label, e, n, W, H, fov, problems) -> bool:
    """Pose 0 = identity, last rows [0 0 0 1], K = the FOV's (shapes: checked by schema)."""
    ok = True
    if "poses" in e:
        P = np.asarray(e["poses"], dtype=np.float64)
        if not np.allclose(P[0], np.eye(4), atol=1e-9):
            problems.append(f"{label}: pose 0 is not the identity (world = first camera frame)")
            ok = False
        if not np.allclose(P[:, 3], [0, 0, 0, 1]):
            problems.append(f"{label}: poses' last row is not [0 0 0 1]")
            ok = False
    if "intrinsics" in e:
        K = np.asarray(e["intrinsics"], dtype=np.float64)
        f = W / (2 * math.tan(math.radians(fov) / 2))
        want = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]])
        if not np.allclose(K, want, rtol=1e-9):
            problems.append(f"{label}: intrinsics differ from the K of fov {fov} at {W}x{H}")
            ok = False
    return ok


def _check_image(p: Path, W: int, H: int, problems: list[str]) -> bool:
    from PIL import Image

    if not p.is_file():
        problems.append(f"{p}: missing image")
        return False
    try:
        with Image.open(p) as im:
            mode, size = im.mode, im.size
            if size == (W, H):  # header first: a decompression bomb is never decoded
                im.load()  # decodes everything: a truncated file raises here
    except Exception as e:  # noqa: BLE001 - any decoder error is the file's problem
        problems.append(f"{p}: image does not decode ({_line(e)})")
        return False
    if mode != "RGB" or size != (W, H):
        problems.append(f"{p}: image is {mode} {size[0]}x{size[1]}, expected RGB {W}x{H}")
        return False
    return True


def _check_depth(p: Path, W: int, H: int, problems: list[str]) -> bool:
    if not p.is_file():
        problems.append(f"{p}: missing depth file")
        return False
    try:
        if p.suffix == ".npy":
            z = np.load(p, allow_pickle=False)
        else:
            from ..dataset.exr import read_exr_depth

            z = read_exr_depth(p)
    except Exception as e:  # noqa: BLE001
        problems.append(f"{p}: depth does not decode ({_line(e)})")
        return False
    if not isinstance(z, np.ndarray):  # e.g. an .npz archive named .npy
        problems.append(f"{p}: depth is not an array file")
        return False
    if z.shape != (H, W) or z.dtype != np.float32:
        problems.append(f"{p}: depth is {z.dtype} {z.shape}, expected float32 ({H}, {W})")
        return False
    if not np.all(np.isfinite(z)):
        problems.append(f"{p}: depth has {int(np.sum(~np.isfinite(z)))} non-finite pixels")
        return False
    if not np.all(z > 0):
        problems.append(f"{p}: depth has {int(np.sum(z <= 0))} pixels <= 0 (nothing hit?)")
        return False
    return True
