"""``stillbox-gen export DIR --to OUT --format gltf [--scene I]``: one scene you can open in any
3-D viewer (Blender, three.js editor, ``trimesh.load``), written through trimesh as a binary
glTF, ``OUT/scene_<I>.glb``.

What it holds (node names in parentheses):

- the box's six walls (``wall_-x`` ... ``wall_+z``) and every primitive (``<kind>_<n>``, n its
  place in the scene description), with the meshes the renderer draws (same tessellation and
  UVs; primitives in their object frame under a node carrying ``T_world_obj``, walls in the
  world frame) and their textures as base-colour images (bundled photos, procedural textures,
  or the ``--textures`` photos when their folder is still there; else a plain grey material);
- the camera path: per frame a node ``frame_<k>`` whose matrix is ``T_world_cam`` (OpenCV
  axes), with a child ``camera_<k>`` (a perspective camera of the frame's intrinsics, turned
  to glTF's camera axes, -z forward and +y up), and ``camera_path``, a line through the
  camera centres;
- one root node ``stillbox_world`` = rotation by 180 degrees about x, so that the world frame
  (frame 0's camera: y down, z forward) stands upright in glTF's y-up viewers. A point's
  stillbox world coordinates are ``inv(root) @`` its glTF coordinates.

Every node's ``extras`` carry what it is (``stillbox``: ``wall`` / ``primitive`` / ``frame`` /
``camera``, the texture id, ``T_world_cam``), so the file can be read back without guessing.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..dataset.index import DATASET_FILE, DatasetError, Sequence
from ..world.mesh_primitives import WALL_FACES
from ..world.meshes import box_meshes
from ..world.primitives import primitive_mesh
from ..world.scene_model import Scene, SceneError
from .export import ExportError

ROOT_NODE = "stillbox_world"
ROOT = np.diag([1.0, -1.0, -1.0, 1.0])  # stillbox world (y down, z forward) -> glTF (y up)
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes -> glTF camera axes
WALLS = [f"wall_{f}" for f in ("-x", "+x", "-y", "+y", "-z", "+z")]


def gltf_name(scene_index: int) -> str:
    return f"scene_{scene_index:06d}.glb"


def pick_scene(seqs: list[Sequence], scene: int | None) -> Sequence:
    """The sequence of global scene index ``scene`` (None: the first in list order)."""
    if not seqs:
        raise DatasetError("the dataset lists no scenes")
    if scene is None:
        return seqs[0]
    for s in seqs:
        if s.scene_index == scene:
            return s
    have = sorted(s.scene_index for s in seqs if s.scene_index is not None)
    raise ExportError(f"--scene {scene}: no such scene in this resolution root "
                      f"(scene indices {have[0]}..{have[-1]})" if have else
                      f"--scene {scene}: the scenes carry no scene index")


def _texture_bank(root_path: Path):
    """The bank the dataset was made with (its dataset.json), or the bundled one."""
    from ..world.textures import TextureBank, TextureError

    try:
        info = json.loads((root_path.parent / DATASET_FILE).read_text())
        folder = info["config"]["output"].get("textures_dir")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        folder = None
    if folder:
        try:
            return TextureBank.from_dir(folder, num_procedural=0)
        except TextureError:
            return None  # the user's photos are gone: plain materials
    return TextureBank.bundled()


def _material(tid: str, bank, cache: dict):
    """One glTF material per texture id (shared by every mesh that uses it)."""
    import trimesh
    from PIL import Image

    if tid in cache:
        return cache[tid]
    image = None
    if bank is not None:
        try:
            image = Image.fromarray(np.asarray(bank.get(tid)))
        except Exception:  # noqa: BLE001 - a texture that cannot be made: a plain material
            image = None
    mat = trimesh.visual.material.PBRMaterial(
        name=tid, baseColorTexture=image, metallicFactor=0.0, roughnessFactor=1.0,
        baseColorFactor=None if image is not None else [160, 160, 160, 255])
    cache[tid] = mat
    return mat


def _trimesh(mesh, tid: str, bank, cache: dict):
    import trimesh

    visual = trimesh.visual.TextureVisuals(uv=np.asarray(mesh.uv, np.float64),
                                           material=_material(tid, bank, cache))
    return trimesh.Trimesh(vertices=np.asarray(mesh.positions, np.float64),
                           faces=np.asarray(mesh.faces, np.int64),
                           vertex_normals=np.asarray(mesh.normals, np.float64),
                           visual=visual, process=False)


def build_scene(seq: Sequence, bank, z_near: float = 0.5, z_far: float = 1000.0):
    """``(trimesh.Scene, cameras)``: the scene of ``seq`` (see the module docstring) and the
    glTF camera of each frame (added to the file by :func:`export_gltf`)."""
    import trimesh

    if not seq.scene:
        raise ExportError(f"{seq.shard_dir}: scene {seq.position} has no scene description "
                          "(the original Still Box records none): nothing to export as glTF")
    try:
        scene = Scene.from_dict(seq.scene)
    except SceneError as e:
        raise DatasetError(f"{seq.shard_dir}: scene {seq.position}: {e}") from None
    out = trimesh.Scene(base_frame="world")
    out.graph.update(frame_from="world", frame_to=ROOT_NODE, matrix=ROOT,
                     metadata={"stillbox": "root", "note": "inv(root) @ p gives stillbox world "
                             "coordinates (OpenCV axes of frame 0's camera, metres)"})
    mats: dict = {}
    b = scene.box
    for name, face, (tid, mesh) in zip(WALLS, WALL_FACES, box_meshes(
            b.extents, b.T_world_box, b.textures, b.texture_scale), strict=True):
        out.add_geometry(_trimesh(mesh, tid, bank, mats), node_name=name, geom_name=name,
                         parent_node_name=ROOT_NODE, transform=np.eye(4),
                         metadata={"stillbox": "wall", "face": str(face), "texture": tid})
    for i, p in enumerate(scene.primitives):
        name = f"{p.kind}_{i}"
        mesh = primitive_mesh(p.kind, p.params, p.segments)
        out.add_geometry(_trimesh(mesh, p.texture, bank, mats), node_name=name,
                         geom_name=name, parent_node_name=ROOT_NODE, transform=p.T_world_obj,
                         metadata={"stillbox": "primitive", "kind": p.kind,
                                   "texture": p.texture})
    W, H = seq.resolution
    K = np.asarray(seq.intrinsics, dtype=np.float64)
    camera = {"type": "perspective", "perspective": {
        "yfov": 2.0 * math.atan(H / (2.0 * K[1, 1])), "aspectRatio": W / H,
        "znear": float(z_near), "zfar": float(z_far)}}
    cameras = []
    for k, T in enumerate(np.asarray(seq.poses, dtype=np.float64)):
        frame = f"frame_{k:03d}"
        out.graph.update(frame_from=ROOT_NODE, frame_to=frame, matrix=T,
                         metadata={"stillbox": "frame", "frame": k,
                                 "T_world_cam": T.reshape(-1).tolist()})
        out.graph.update(frame_from=frame, frame_to=f"camera_{k:03d}", matrix=CV_TO_GL,
                         metadata={"stillbox": "camera", "frame": k})
        cameras.append({**camera, "name": f"camera_{k:03d}"})
    centres = np.asarray(seq.poses, dtype=np.float64)[:, :3, 3]
    if len(centres) >= 2:
        path = trimesh.load_path(centres)  # (N, 3): one polyline
        out.add_geometry(path, node_name="camera_path", geom_name="camera_path",
                         parent_node_name=ROOT_NODE, metadata={"stillbox": "camera_path"})
    return out, cameras


def export_gltf(src: str | Path, dst: str | Path, *, resolution: int | None = None,
                scene: int | None = None, overwrite: bool = False) -> Path:
    """Write ``dst/scene_<I>.glb`` for scene ``I`` of ``src`` (None: the first). Returns the
    file. The destination follows the other exports' rules (new or empty folder; with
    ``overwrite`` one that holds only what an export wrote)."""
    from trimesh.exchange.gltf import export_glb

    from .export import check_destination
    from .preview import pick_root

    src, dst = Path(src), Path(dst)
    root = pick_root(src, resolution)
    check_destination(dst, src, overwrite)
    seq = pick_scene(root.sequences(), scene)
    try:
        cfg = json.loads((root.path.parent / DATASET_FILE).read_text())["config"]["render"]
        z_near, z_far = float(cfg["z_near"]), float(cfg["z_far"])
    except (OSError, ValueError, KeyError, TypeError):
        z_near, z_far = 0.5, 1000.0
    out, cameras = build_scene(seq, _texture_bank(root.path), z_near, z_far)

    def add_cameras(tree: dict) -> None:
        """glTF cameras on the ``camera_<k>`` nodes (trimesh writes one camera at most)."""
        tree["cameras"] = cameras
        index = {c["name"]: i for i, c in enumerate(cameras)}
        for node in tree.get("nodes", []):
            if node.get("name") in index:
                node["camera"] = index[node["name"]]

    data = export_glb(out, tree_postprocessor=add_cameras)
    dst.mkdir(parents=True, exist_ok=True)
    path = dst / gltf_name(seq.scene_index if seq.scene_index is not None else seq.position)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return path
