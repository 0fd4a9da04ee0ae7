"""``stillbox-gen doctor``: can this machine render, how fast, and what to fix if not.

Reports the versions that matter (numpy, PyOpenGL, pyrender, ...) and the GL environment
variables, checks that the bundled texture photos (package data) load, probes each backend
(EGL: devices and display initialisation; OSMesa: the library and
``OSMesaCreateContextAttribs``) with ctypes, then renders a test scene on each backend that
probed well, in a subprocess per backend (one process cannot switch GL platforms), timing it.
Every problem is printed with its fix (the Debian package to install, the pip pin, the env
variable). Exit 0 when at least one backend renders and the textures load, else 1.
"""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from importlib import metadata

# pyrender and PyOpenGL are optional: stillbox renders through its own ctypes GL layer; they
# serve only the pyrender fallback (STILLBOX_GL_CONTEXT=pyrender) and the stock comparison.
PACKAGES = [("numpy", True), ("PyOpenGL", False), ("pyrender", False), ("trimesh", True),
            ("pillow", True), ("simplejpeg", True), ("OpenEXR", False), ("tqdm", True),
            ("ray", False)]
PROBE_SIZE = 128
PROBE_FRAMES = 20


@dataclass
class Finding:
    level: str  # "ok" | "info" | "warn" | "FAIL"
    what: str
    fix: str = ""

    def lines(self) -> list[str]:
        out = [f"[{self.level:>4}] {self.what}"]
        if self.fix:
            out.append(f"       fix: {self.fix}")
        return out


def package_versions() -> dict[str, str | None]:
    out = {}
    for name, _ in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _version_tuple(v: str) -> tuple[int, ...]:
    parts = []
    for p in v.split(".")[:3]:
        digits = "".join(ch for ch in p if ch.isdigit())
        parts.append(int(digits or 0))
    return tuple(parts)


def egl_device_count() -> int | None:
    """Number of EGL devices (``eglQueryDevicesEXT``), None when it cannot be asked."""
    from ..gl import renderer as render

    egl = render._load_any(render.EGL_LIBS)
    if egl is None:
        return None
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    query = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
    if not query:
        return None
    fn = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                          ctypes.POINTER(ctypes.c_int))(query)
    n, devices = ctypes.c_int(0), (ctypes.c_void_p * 32)()
    return n.value if fn(32, devices, ctypes.byref(n)) else None


def render_probe(backend: str, device: int | None = None, timeout: float = 180) -> dict:
    """Render the test scene in a fresh interpreter; ``{"ok", "renderer", "ms", "error"}``."""
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    env["STILLBOX_GL"] = backend
    cmd = [sys.executable, "-m", "stillbox_gen.tools.doctor", "--probe", backend]
    if device is not None:
        cmd += ["--device", str(device)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"ok": False, "error": f"test render timed out after {timeout:.0f} s"}
    for line in reversed(res.stdout.strip().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    tail = (res.stderr.strip().splitlines() or ["no output"])[-1]
    return {"ok": False, "error": f"test render process exited {res.returncode}: {tail}"}


def _probe_main(backend: str, device: int | None) -> None:
    """In the probe subprocess: render PROBE_FRAMES frames of a synthetic scene; print JSON."""
    import numpy as np

    result: dict = {"ok": False}
    try:
        from ..gl.fake import synthetic_meshes
        from ..gl.renderer import GLRenderer
        from ..world.geometry import intrinsics_from_fov, make_transform

        meshes = synthetic_meshes(np.random.default_rng(0))
        tex = {}

        def texture(tid: str) -> np.ndarray:
            if tid not in tex:  # a checkerboard per id: no texture files needed
                k = int(tid.split(":")[-1]) + 2
                yy, xx = np.mgrid[0:64, 0:64]
                tex[tid] = np.where(((xx // k + yy // k) % 2)[..., None], 220, 40).astype(np.uint8)
                tex[tid] = np.repeat(tex[tid], 3, axis=2)
            return tex[tid]

        r = GLRenderer(texture, backend=backend, device_index=device)
        K = intrinsics_from_fov(PROBE_SIZE, PROBE_SIZE, 90.0)
        poses = [make_transform(np.eye(3), np.array([0.0, 0.0, 0.05 * k]))
                 for k in range(PROBE_FRAMES)]
        rgb, depth = r.render(meshes, poses[0], K, PROBE_SIZE, PROBE_SIZE)  # context + upload
        t0 = time.perf_counter()
        for T in poses:
            rgb, depth = r.render(meshes, T, K, PROBE_SIZE, PROBE_SIZE)
        ms = (time.perf_counter() - t0) * 1000 / len(poses)
        name = "?"
        try:
            from OpenGL import GL

            name = GL.glGetString(GL.GL_RENDERER).decode()
        except Exception:  # noqa: BLE001 - the name is a nicety
            pass
        hit = float(np.mean(depth > 0))
        result = {"ok": bool(hit > 0.99 and rgb.std() > 1), "backend": r.backend,
                  "renderer": name, "ms": round(ms, 2), "hit_fraction": hit}
        if not result["ok"]:
            result["error"] = (f"rendered a wrong image (depth hit {hit:.2f}, "
                               f"rgb std {rgb.std():.1f})")
        r.close()
    except Exception as e:  # noqa: BLE001 - reported to the parent
        result["error"] = f"{type(e).__name__}: {e}".splitlines()[0]
    print(json.dumps(result), flush=True)


def texture_finding() -> Finding:
    """Do the bundled photos load (the first ``generate`` needs them)? Each is decoded."""
    from ..world.textures import BUNDLED_DIR, TextureBank, TextureError, bundled_licences

    try:
        bank = TextureBank.bundled(size=16)
        photos = [t for t in bank.ids if t.startswith("photo:")]
        for tid in photos:
            bank.get(tid)
        missing = sorted(set(photos) - {r["id"] for r in bundled_licences()})
        if missing:
            raise TextureError(f"no licence record for {missing[0]}")
    except TextureError as e:
        return Finding("FAIL", f"bundled textures: {e}",
                       "reinstall stillbox (its wheel carries stillbox_gen/photos); or generate "
                       "with --textures DIR (your own photos)")
    return Finding("ok", f"bundled textures: {len(photos)} photos load from {BUNDLED_DIR}")


def diagnose(render: bool = True, all_devices: bool = False) -> tuple[list[Finding], list[str]]:
    """Run every check: (findings, the backends that rendered)."""
    from ..gl import renderer as R

    found: list[Finding] = [texture_finding()]
    vers = package_versions()
    for name, required in PACKAGES:
        if vers[name] is None:
            level = "FAIL" if required else "info"
            why = "required" if required else "optional"
            fix = {"pyrender": "pip install pyrender==0.1.45 scipy (the pyrender extra; only "
                               "for the pyrender fallback, STILLBOX_GL_CONTEXT=pyrender, and "
                               "the stock comparison bench)",
                   "PyOpenGL": "pip install pyrender==0.1.45 (it brings PyOpenGL; only for "
                               "the pyrender fallback)",
                   "ray": "pip install 'ray[default]' (for --executor ray)",
                   "simplejpeg": "pip install simplejpeg (the default JPEG encoder; or "
                                 "generate with --jpeg-encoder pillow)"}.get(
                       name, f"pip install {name}")
            found.append(Finding(level, f"{name} not installed ({why})", fix))
    if vers["PyOpenGL"] and _version_tuple(vers["PyOpenGL"]) < (3, 1, 4):
        found.append(Finding("info", f"PyOpenGL {vers['PyOpenGL']} lacks "
                                     "OSMesaCreateContextAttribs: the pyrender fallback cannot "
                                     "use OSMesa (stillbox's own OSMesa path needs no PyOpenGL)",
                             "only if you need that fallback: pip install --no-deps "
                             "pyrender==0.1.45 'PyOpenGL>=3.1.7' (pip check then reports "
                             "pyrender's PyOpenGL==3.1.0 pin)"))
    if vers["numpy"] and _version_tuple(vers["numpy"]) >= (2,):
        found.append(Finding("info", f"numpy {vers['numpy']}: pyrender's np.infty is shimmed by "
                                     "stillbox (nothing to do)"))
    plat = os.environ.get("PYOPENGL_PLATFORM")
    if plat and plat not in ("egl", "osmesa"):
        found.append(Finding("warn", f"PYOPENGL_PLATFORM={plat} is not a headless platform",
                             "unset PYOPENGL_PLATFORM; choose the backend with "
                             "STILLBOX_GL=egl|osmesa"))
    choice = os.environ.get("STILLBOX_GL", "").strip().lower()
    if choice and choice not in R.BACKENDS:
        found.append(Finding("FAIL", f"STILLBOX_GL={choice!r} is not one of {R.BACKENDS}",
                             "export STILLBOX_GL=egl (or osmesa, or unset it for auto)"))
    working: list[str] = []
    # --- EGL
    why = R.probe_egl(0)
    if why is not None:
        found.append(Finding("FAIL", f"EGL: {why}", f"apt-get install {R.EGL_PACKAGES} (a GPU "
                                                       "also needs its vendor's EGL driver)"))
    else:
        n = egl_device_count()
        devices = list(range(n or 1)) if all_devices else [0]
        for dev in devices:
            _render_finding(found, working, "egl", dev, n, render)
    # --- OSMesa
    why = R.probe_osmesa()
    if why is not None:
        found.append(Finding("FAIL", f"OSMesa: {why}", f"apt-get install {R.OSMESA_PACKAGES}"))
    else:
        _render_finding(found, working, "osmesa", None, None, render)
    return found, working


def _render_finding(found, working, backend, dev, n_devices, render: bool) -> None:
    from ..gl import renderer as R

    label = "EGL" if backend == "egl" else "OSMesa"
    where = "library"
    if dev is not None:
        where = f"{n_devices if n_devices is not None else '?'} device(s), device {dev}"
    if not render:
        found.append(Finding("ok", f"{label}: {where} initialises (test render skipped)"))
        working.append(backend)
        return
    r = render_probe(backend, dev)
    if r.get("ok"):
        found.append(Finding("ok", f"{label}: {where} renders on {r['renderer']}: {r['ms']:.1f} ms "
                                   f"per {PROBE_SIZE}x{PROBE_SIZE} frame (RGB + depth)"))
        if backend not in working:
            working.append(backend)
        if "llvmpipe" in str(r.get("renderer", "")).lower():
            found.append(Finding("info", f"{label} renders in software (Mesa llvmpipe, no GPU): "
                                         "parallel runs pin LP_NUM_THREADS=1 per worker"))
    else:
        pkgs = R.EGL_PACKAGES if backend == "egl" else R.OSMESA_PACKAGES
        found.append(Finding("FAIL", f"{label}: {where} probes fine but cannot render: "
                                     f"{r.get('error')}",
                             f"apt-get install --reinstall {pkgs}; or try STILLBOX_GL="
                             f"{'osmesa' if backend == 'egl' else 'egl'}"))


def run_doctor(render: bool = True, all_devices: bool = False, out=None) -> int:
    out = out or sys.stdout
    vers = package_versions()
    print(f"stillbox-gen doctor: python {sys.version.split()[0]}, "
          + ", ".join(f"{k} {v}" for k, v in vers.items() if v), file=out)
    env = {k: os.environ.get(k) for k in ("STILLBOX_GL", "PYOPENGL_PLATFORM", "EGL_DEVICE_ID",
                                          "LP_NUM_THREADS", "STILLBOX_EGL_DEVICES")}
    print("env: " + " ".join(f"{k}={v if v is not None else '(unset)'}" for k, v in env.items()),
          file=out)
    found, working = diagnose(render, all_devices)
    for f in found:
        for line in f.lines():
            print(line, file=out)
    textures_ok = not any(f.level == "FAIL" and f.what.startswith("bundled textures")
                          for f in found)
    if working and textures_ok:
        print(f"OK: {len(working)} backend(s) work ({', '.join(working)}); auto uses "
              f"{'egl' if 'egl' in working else working[0]}", file=out)
        return 0
    if working:
        print("FAILED: rendering works but the bundled textures do not load; apply the fix "
              "above", file=out)
        return 1
    print("FAILED: no OpenGL backend can render; apply a fix above and rerun stillbox-gen doctor",
          file=out)
    return 1


if __name__ == "__main__":  # the probe subprocess: python -m stillbox_gen.tools.doctor --probe egl
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--probe", choices=["egl", "osmesa"], required=True)
    ap.add_argument("--device", type=int)
    a = ap.parse_args()
    _probe_main(a.probe, a.device)
