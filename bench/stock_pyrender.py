"""Stock pyrender on the same scenes as bench_generate.py's render-only column (a child process).

Run by ``bench/bench_generate.py --stock-pyrender`` (never by the tests); alone::

    LP_NUM_THREADS=0 taskset -c 0 .venv/bin/python bench/stock_pyrender.py --resolution 64

What "stock" means: pyrender 0.1.45 used the way its documentation shows, with nothing of this
project's renderer: ``trimesh.Trimesh`` meshes with UV texture visuals -> ``pyrender.Mesh.
from_trimesh``, one ``pyrender.Scene`` per scene with an ``IntrinsicsCamera`` and the scene's
world-fixed lights as ``DirectionalLight`` nodes (lit) or ``RenderFlags.FLAT`` (flat), and
``OffscreenRenderer.render`` for RGB + depth (its default 4x MSAA framebuffer on EGL). The
same meshes (``meshes.scene_meshes``), poses, intrinsics and clip planes as ours; the images
are not the same (pyrender's PBR shading, MSAA), the work per frame is. Warm like ours: every
scene is rendered once before timing, so textures and buffers are on the GPU side.

Prints one JSON line: ``{"fps_cpu": ..., "fps_wall": ..., "frames": ...}`` (best of
``--repeat``; fps per CPU-second of this process, all threads, as bench_generate.py reports).
"""

from __future__ import annotations

import argparse
import json
import os
import time


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--shading", default="lit", choices=["flat", "lit"])
    args = ap.parse_args(argv)

    from stillbox_gen.gl.renderer import select_backend

    os.environ["PYOPENGL_PLATFORM"] = select_backend("auto")  # before pyrender imports OpenGL
    import numpy as np

    if not hasattr(np, "infty"):  # numpy >= 2: pyrender.mesh still uses np.infty
        np.infty = np.inf
    import pyrender
    import trimesh
    from PIL import Image

    from stillbox_gen import pipeline
    from stillbox_gen.core.presets import preset_config
    from stillbox_gen.gl.renderer import T_CAM_GL, pyrender_intrinsics
    from stillbox_gen.world.geometry import intrinsics_from_fov
    from stillbox_gen.world.meshes import scene_meshes
    from stillbox_gen.world.textures import TextureBank

    res = args.resolution
    cfg = preset_config("stillbox").override({
        "num_scenes": args.scenes, "seed": 0, "render.resolutions": (res,),
        "render.shading": args.shading, "trajectory.num_frames": args.frames,
        "output.scenes_per_shard": args.scenes, "output.split_fractions": (1.0, 0.0, 0.0),
    }).validate()
    bank = TextureBank.bundled()
    K = intrinsics_from_fov(res, res, cfg.render.hfov_deg)
    fx, fy, cx, cy = pyrender_intrinsics(K)
    lit = args.shading == "lit"
    flags = pyrender.RenderFlags.NONE if lit else pyrender.RenderFlags.FLAT
    images = {}
    scenes = []
    for i in range(args.scenes):
        spec = pipeline.build_scene(cfg, i, bank)
        amb = cfg.render.ambient if lit else 1.0
        scene = pyrender.Scene(ambient_light=np.full(3, amb), bg_color=np.zeros(4))
        for tex, m in scene_meshes(spec.scene).items():
            if tex not in images:
                images[tex] = Image.fromarray(bank.get(tex))
            visual = trimesh.visual.TextureVisuals(uv=m.uv, image=images[tex])
            tm = trimesh.Trimesh(vertices=m.positions, faces=m.faces, vertex_normals=m.normals,
                                 visual=visual, process=False)
            scene.add(pyrender.Mesh.from_trimesh(tm, smooth=True))
        for light in getattr(spec.scene, "lights", ()) if lit else ():
            d = np.asarray(light.direction, float)  # towards the light; pyrender's shines -z
            z = -d / np.linalg.norm(d)
            x = np.cross([0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0], z)
            x /= np.linalg.norm(x)
            pose = np.eye(4)
            pose[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
            scene.add(pyrender.DirectionalLight(intensity=(1 - amb) * light.intensity * 3.0),
                      pose=pose)
        cam = scene.add(pyrender.IntrinsicsCamera(fx, fy, cx, cy, cfg.render.z_near,
                                                  cfg.render.z_far))
        scenes.append((scene, cam, spec.motion.poses()))
    renderer = pyrender.OffscreenRenderer(res, res)

    def render_all(first_only: bool = False) -> None:
        for scene, cam, poses in scenes:
            for T in poses[:1] if first_only else poses:
                scene.set_pose(cam, T @ T_CAM_GL)
                color, depth = renderer.render(scene, flags=flags)

    render_all(first_only=True)  # warm-up: shaders compiled, textures and buffers uploaded
    best_cpu = best_wall = float("inf")
    for _ in range(args.repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        render_all()
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    renderer.delete()
    n = sum(len(p) for _, _, p in scenes)
    print(json.dumps({"fps_cpu": n / best_cpu, "fps_wall": n / best_wall, "frames": n}))


if __name__ == "__main__":
    main()
