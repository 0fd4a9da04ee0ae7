"""`stillbox-gen doctor`: renders a test frame per backend here; names the fix for each
problem it is shown (missing libraries simulated by pointing the probes at absent names)."""

from __future__ import annotations

import io

from stillbox_gen.cli import main
from stillbox_gen.gl import renderer as render
from stillbox_gen.tools import doctor


def test_doctor_renders_on_both_backends_here(capsys):
    assert main(["doctor"]) == 0
    out = capsys.readouterr().out
    assert "numpy " in out and "PyOpenGL " in out
    for label in (" device(s), device 0 renders on", "OSMesa: library renders on"):
        line = next(x for x in out.splitlines() if label in x)
        assert line.startswith("[  ok]") and "ms per 128x128 frame" in line
        ms = float(line.split(": ")[-1].split(" ms")[0])
        assert 0 < ms < 2000
    assert out.strip().splitlines()[-1].startswith("OK: 2 backend(s) work (egl, osmesa)")


def test_missing_egl_is_reported_with_its_fix(monkeypatch):
    monkeypatch.setattr(render, "EGL_LIBS", ("libEGL-absent.so.9",))
    buf = io.StringIO()
    assert doctor.run_doctor(render=False, out=buf) == 0  # OSMesa still works
    text = buf.getvalue()
    assert "[FAIL] EGL: libEGL-absent.so.9 not found" in text
    assert f"fix: apt-get install {render.EGL_PACKAGES}" in text
    monkeypatch.setattr(render, "OSMESA_LIBS", ("libOSMesa-absent.so",))
    buf = io.StringIO()
    assert doctor.run_doctor(render=False, out=buf) == 1
    text = buf.getvalue()
    assert f"fix: apt-get install {render.OSMESA_PACKAGES}" in text
    assert text.strip().splitlines()[-1].startswith("FAILED: no OpenGL backend")


def test_old_pyopengl_and_bad_env_are_flagged(monkeypatch):
    real = doctor.package_versions()
    monkeypatch.setattr(doctor, "package_versions", lambda: {**real, "PyOpenGL": "3.1.0"})
    monkeypatch.setenv("PYOPENGL_PLATFORM", "glx")
    monkeypatch.setenv("STILLBOX_GL", "vulkan")
    found, _ = doctor.diagnose(render=False)
    text = "\n".join(line for f in found for line in f.lines())
    assert "PyOpenGL 3.1.0 lacks OSMesaCreateContextAttribs" in text and "PyOpenGL>=3.1.7" in text
    assert "PYOPENGL_PLATFORM=glx" in text and "unset PYOPENGL_PLATFORM" in text
    assert "[FAIL] STILLBOX_GL='vulkan'" in text


def test_a_render_failure_is_reported(monkeypatch):
    monkeypatch.setattr(
        doctor, "render_probe", lambda backend, dev=None: {"ok": False, "error": "GLError: boom"}
    )
    found, working = doctor.diagnose(render=True)
    assert working == []
    fails = [f for f in found if f.level == "FAIL"]
    assert len(fails) == 2 and all("cannot render: GLError: boom" in f.what for f in fails)
    assert all("STILLBOX_GL=" in f.fix for f in fails)


def test_doctor_checks_the_bundled_textures(monkeypatch, tmp_path):
    from stillbox_gen.world import textures

    buf = io.StringIO()
    assert doctor.run_doctor(render=False, out=buf) == 0
    line = next(x for x in buf.getvalue().splitlines() if "bundled textures" in x)
    assert line.startswith("[  ok]")
    assert f"{len(textures.bundled_photo_files())} photos load" in line
    # A package without its photos (the bug of a wheel that lacked them): FAIL, exit 1.
    monkeypatch.setattr(textures, "BUNDLED_DIR", tmp_path / "absent")
    monkeypatch.setattr(textures.bundled_photo_files, "__defaults__", (tmp_path / "absent",))
    buf = io.StringIO()
    assert doctor.run_doctor(render=False, out=buf) == 1
    text = buf.getvalue()
    assert "[FAIL] bundled textures: bundled texture directory" in text
    assert "fix: reinstall stillbox" in text
    assert text.strip().splitlines()[-1].startswith("FAILED: rendering works but the bundled")
