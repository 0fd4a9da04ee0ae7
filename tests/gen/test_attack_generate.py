"""Hostile input to ``stillbox-gen generate`` (docs/safety.md).

``--overwrite`` deletes only what stillbox wrote (a foreign file in the way -> refused, nothing
deleted); values that used to pass validation and render garbage are refused with one line
before anything is written; unreadable config files, run state and texture folders are one
line; stale temp files of a killed run are cleaned by the next one.
"""

from __future__ import annotations

import importlib.util
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from fixtures import dead_pid, one_line, run, snapshot

from stillbox_gen.cli import main as gen

REPO = Path(__file__).resolve().parents[2]
NO_RAY = importlib.util.find_spec("ray") is None
SMALL = ["--renderer", "fake", "--quiet", "--scenes", "2", "--frames", "2",
         "--set", "output.split_fractions=1,0,0"]


def generate(out: Path, *extra) -> list:
    return ["generate", "--out", out, *SMALL, *extra]


@pytest.fixture
def ds(tmp_path, capsys) -> Path:
    out = tmp_path / "ds"
    rc, _, err = run(gen, generate(out), capsys)
    assert rc == 0, err
    return out


# ----------------------------------------------------------------------------- --overwrite


def _state_symlink(o: Path) -> None:
    os.replace(o / ".stillbox", o / "elsewhere")
    (o / ".stillbox").symlink_to(o / "elsewhere")


NOT_OURS = "not written by stillbox-gen"
PLANTS = [
    ("file-in-root", lambda o: (o / "64" / "notes.txt").write_text("mine"), "notes.txt"),
    ("dir-in-root", lambda o: (o / "64" / "mydir").mkdir(), "mydir"),
    ("file-in-shard", lambda o: (o / "64" / "0000" / "notes.txt").write_text("mine"), "0000"),
    ("foreign-shard-name", lambda o: (o / "64" / "0007").mkdir(), "0007"),  # no metadata.json
    ("foreign-dataset-json", lambda o: (o / "dataset.json").write_text('{"mine": 1}'),
     "dataset.json"),
    ("foreign-readme", lambda o: (o / "README.md").write_text("# my notes\n"), "README.md"),
    ("state-symlink", _state_symlink, "not a stillbox run-state folder"),
]


@pytest.mark.parametrize("plant,needle", [p[1:] for p in PLANTS], ids=[p[0] for p in PLANTS])
def test_overwrite_refuses_foreign_entries_and_deletes_nothing(ds, capsys, plant, needle):
    plant(ds)
    before = snapshot(ds)
    rc, _, err = run(gen, generate(ds, "--seed", "3", "--overwrite"), capsys)
    one_line(err, rc, 2, needle)
    assert snapshot(ds) == before, "nothing may be deleted or written"


def test_overwrite_replaces_our_dataset_and_keeps_foreign_files_beside_it(ds, capsys):
    (ds / "keep.txt").write_text("mine")
    (ds / "notes").mkdir()
    rc, _, err = run(gen, generate(ds, "--seed", "3", "--resolutions", "32", "--overwrite"),
                     capsys)
    assert rc == 0, err
    assert (ds / "keep.txt").read_text() == "mine" and (ds / "notes").is_dir()
    assert not (ds / "64").exists(), "the replaced run's resolution root is ours: removed"
    assert json.loads((ds / "dataset.json").read_text())["resolutions"] == [32]


def test_overwrite_removes_the_old_preview_but_not_the_users_files_in_it(ds, capsys):
    assert gen(["preview", str(ds), "--no-gif"]) == 0 and gen(["preview", str(ds)]) == 0
    ours = sorted(p.name for p in (ds / "preview").iterdir())
    assert "contact_sheet.png" in ours and any(n.endswith(".gif") for n in ours)
    rc, _, err = run(gen, generate(ds, "--seed", "3", "--overwrite"), capsys)
    assert rc == 0, err
    assert not (ds / "preview").exists(), "the replaced dataset's preview is ours: removed"
    # a file of the user's in preview/ (or one that only has our name) stays, with its folder
    assert gen(["preview", str(ds), "--no-gif"]) == 0
    (ds / "preview" / "notes.txt").write_text("mine")
    (ds / "preview" / "scene_0000_0000.gif").write_text("not a gif")
    rc, _, err = run(gen, generate(ds, "--seed", "4", "--overwrite"), capsys)
    assert rc == 0, err
    assert sorted(p.name for p in (ds / "preview").iterdir()) == ["notes.txt",
                                                                 "scene_0000_0000.gif"]
    assert (ds / "preview" / "notes.txt").read_text() == "mine"


def test_dataset_json_records_the_renderer_and_library_versions(ds):
    env = json.loads((ds / "dataset.json").read_text())["environment"]
    assert env["renderer"] == {"backend": "fake", "vendor": "stillbox",
                               "renderer": "FakeRenderer", "version": "-"}
    import numpy
    import PIL

    from stillbox_gen import __version__
    libs = env["libraries"]
    assert libs["numpy"] == numpy.__version__ and libs["Pillow"] == PIL.__version__
    assert libs["stillbox"] == __version__ and "simplejpeg" in libs and "OpenEXR" in libs
    # a resumed run that renders nothing keeps the renderer the shards were made with
    (ds / "dataset.json").unlink()
    assert gen([str(a) for a in generate(ds)]) == 0
    assert json.loads((ds / "dataset.json").read_text())["environment"]["renderer"] == \
        env["renderer"]


def test_resume_refuses_a_foreign_folder_where_a_shard_goes(tmp_path, capsys):
    out = tmp_path / "ds"
    args = generate(out, "--scenes", "4", "--scenes-per-shard", "1")
    env = {**os.environ, "PYTHONPATH": str(REPO), "STILLBOX_KILL_AT": "published:1"}
    killed = subprocess.run([sys.executable, "-m", "stillbox_gen", *map(str, args)], env=env,
                            capture_output=True, timeout=120)
    assert killed.returncode < 0
    (out / "64" / "0002").mkdir()
    (out / "64" / "0002" / "thesis.tex").write_text("mine")
    rc, _, err = run(gen, args, capsys)
    one_line(err, rc, 2, "0002", "not written by stillbox-gen")
    assert (out / "64" / "0002" / "thesis.tex").read_text() == "mine"


# ----------------------------------------------------------------------------- values


BAD_VALUES = [
    (["--set", "render.z_far=Infinity"], "render.z_far"),
    (["--set", "render.z_far=NaN"], "render.z_far"),
    (["--set", "scene.wall_texture_repeats_range=[1,Infinity]"],
     "scene.wall_texture_repeats_range"),
    (["--set", "scene.light_intensities=[0.5,NaN]"], "scene.light_intensities"),
    (["--set", "render.hfov_deg=true"], "render.hfov_deg"),
    (["--set", "num_scenes=false"], "num_scenes"),
    (["--set", "trajectory.rotation=1"], "trajectory.rotation"),
    (["--set", "scene.primitive_kinds={\"a\":1}"], "scene.primitive_kinds"),
    (["--set", "render.resolutions=[64.5]"], "render.resolutions"),
    (["--set", "seed=1e400"], "seed"),
    (["--fov", "inf"], "render.hfov_deg"),
    (["--set", "render.z_far=600"], "render.z_far"),  # a 400 m box's far walls: clipped
    (["--set", "render.z_far=1e9"], "depth precision"),
    (["--set", "scene.num_primitives_range=[1,1000000000]"], "num_primitives_range"),
    (["--set", "scene.sphere_segments=[100000,3]"], "sphere_segments"),
    (["--set", "render=5"], "unknown config key 'render'"),
    (["--ray-timeout", "0"], "--ray-timeout"),
]


@pytest.mark.parametrize("args,needle", BAD_VALUES, ids=[" ".join(a) for a, _ in BAD_VALUES])
def test_values_that_rendered_garbage_are_refused(tmp_path, capsys, args, needle):
    out = tmp_path / "out"
    rc, _, err = run(gen, generate(out, *args), capsys)
    line = one_line(err, rc, 2, needle)
    assert "render. " not in line
    assert not out.exists()


@pytest.mark.parametrize("content,needle", [
    (b"[]", "must hold a JSON object"), (b"null", "must hold a JSON object"),
    (b'"a string"', "must hold a JSON object"), (b"\xff\xfe\x00", "cannot read --config"),
    (b"[" * 100_000, "cannot read --config"), (b'{"render": {"z_far": Infinity}}', "z_far"),
    (b'{"config": [1]}', "must be a JSON object"), (b'{"render": []}', "render must be"),
], ids=["list", "null", "string", "not-utf8", "deep", "infinity", "config-list", "section"])
def test_config_files_that_are_not_configs(tmp_path, capsys, content, needle):
    cfg = tmp_path / "c.json"
    cfg.write_bytes(content)
    rc, _, err = run(gen, generate(tmp_path / "out", "--config", cfg), capsys)
    one_line(err, rc, 2, needle)
    assert not (tmp_path / "out").exists()
    rc, _, err = run(gen, generate(tmp_path / "out", "--config", tmp_path), capsys)
    one_line(err, rc, 2, "cannot read --config")


def test_a_huge_scene_count_fails_the_space_check_at_once(tmp_path):
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "stillbox_gen", "generate", "--out",
                          str(tmp_path / "o"), "--renderer", "fake", "--quiet",
                          "--scenes", str(10**12)], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    one_line(res.stderr, res.returncode, 2, "not enough space")
    assert time.monotonic() - t0 < 30 and not (tmp_path / "o").exists()


def test_the_space_message_on_a_small_disk(tmp_path, monkeypatch, capsys):
    import shutil

    monkeypatch.setattr(shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(10**6, 0, 5000))
    rc, _, err = run(gen, generate(tmp_path / "o"), capsys)
    line = one_line(err, rc, 2, "not enough space", "5 kB free")
    assert "0.00 GB" not in line


# ----------------------------------------------------------------------------- run state


def test_garbage_run_state_and_a_lock_directory(ds, capsys):
    (ds / ".stillbox" / "config.json").write_bytes(b"\x00garbage")
    rc, _, err = run(gen, generate(ds), capsys)
    one_line(err, rc, 2, "config.json is unreadable", "--overwrite")
    rc, _, err = run(gen, generate(ds, "--overwrite"), capsys)
    assert rc == 0, err
    (ds / ".stillbox" / "lock").unlink()
    (ds / ".stillbox" / "lock").mkdir()
    rc, _, err = run(gen, generate(ds), capsys)
    one_line(err, rc, 2, "lock")


def test_stale_temp_files_of_a_killed_run_are_cleaned(ds, capsys):
    stale = ds / ".stillbox" / f".config.json.tmp-{dead_pid()}"
    stale.write_text("{")
    rc, _, err = run(gen, generate(ds), capsys)
    assert rc == 0, err
    assert not stale.exists()


# ----------------------------------------------------------------------------- textures


def test_texture_folders_that_are_not(tmp_path, capsys):
    from PIL import Image

    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    photo = tmp_path / "p.jpg"
    Image.new("RGB", (8, 8)).save(photo)
    bomb_dir = tmp_path / "bombs"
    bomb_dir.mkdir()
    Image.new("1", (20000, 20000)).save(bomb_dir / "bomb.png")  # 400 Mpx, a few kB
    for arg, needle in [(loop, "symlink loop"), (photo, "is not a directory"),
                        (bomb_dir, "too large to decode safely")]:
        rc, _, err = run(gen, generate(tmp_path / "o", "--textures", arg), capsys)
        one_line(err, rc, 2, needle)
        assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- Ray


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(NO_RAY, reason="ray is not installed")
def test_a_ray_address_where_nothing_listens(tmp_path):
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "stillbox_gen", *map(str, generate(
        tmp_path / "o", "--ray-address", f"127.0.0.1:{_free_port()}", "--ray-timeout", "3"))],
        capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    one_line(res.stderr, res.returncode, 2, "cannot join the Ray cluster", "127.0.0.1")
    assert time.monotonic() - t0 < 20


@pytest.mark.skipif(NO_RAY, reason="ray is not installed")
def test_a_ray_address_where_something_else_listens(tmp_path):
    """Something accepts the connection but is not Ray: bounded by --ray-timeout, one line."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(16)
    port = srv.getsockname()[1]

    def serve():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            conn.sendall(b"HTTP/1.1 404 Not Found\r\n\r\n")
            conn.close()

    threading.Thread(target=serve, daemon=True).start()
    try:
        t0 = time.monotonic()
        res = subprocess.run([sys.executable, "-m", "stillbox_gen", *map(str, generate(
            tmp_path / "o", "--ray-address", f"127.0.0.1:{port}", "--ray-timeout", "1"))],
            capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)},
            timeout=120)
    finally:
        srv.close()
    one_line(res.stderr, res.returncode, 2, "Ray cluster")
    assert time.monotonic() - t0 < 60
