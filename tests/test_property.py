"""Property-based attack (Hypothesis): random configs and random ``metadata.json`` /
``dataset.json`` mutations fed to validation, the reader and ``verify``. The property: the
input is valid, or the answer is ONE line naming the problem (a ConfigError / DatasetError,
or exit code 2 with one stderr line) — never a traceback, never another exception type.
"""

from __future__ import annotations

import copy
import json
import math
import os

import pytest
from fixtures import make_bed
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stillbox_gen import FORMAT_VERSION
from stillbox_gen.cli import main as gen
from stillbox_gen.core.config import ConfigError, GeneratorConfig
from stillbox_gen.core.presets import preset_config
from stillbox_gen.dataset.index import DatasetError, open_resolution_root
from stillbox_gen.tools.verify import verify
from trainer.config import ConfigError as TrainConfigError
from trainer.methods import config_from_dict, run_config

# 40 examples each keeps the suite fast; STILLBOX_HYPOTHESIS_EXAMPLES=2000 for a long hunt
EXAMPLES = int(os.environ.get("STILLBOX_HYPOTHESIS_EXAMPLES", "40"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES <= 40,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**20, 10**20), st.sampled_from([0, 1, 2, 64]),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 0.5, 1.0, 1e308]),
    st.text(max_size=8), st.sampled_from(["../x", "/etc/passwd", "", "a\x00b", "jpg", "off"]))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=6), inner, max_size=4)),
    max_leaves=12)


def _leaves(d: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in d.items():
        out += _leaves(v, f"{prefix}{k}.") if isinstance(v, dict) else [prefix + k]
    return out


GEN_KEYS = _leaves(preset_config("tiny").to_dict()) + ["scene", "render", "nope.nope"]


def _one_line_error(exc: BaseException) -> None:
    text = str(exc)
    assert text and "\n" not in text and "Traceback" not in text, text


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(GEN_KEYS), values), min_size=1, max_size=4))
def test_random_generator_configs_validate_or_fail_in_one_line(tmp_path, capsys, changes):
    data = preset_config("tiny").to_dict()
    for key, value in changes:
        node, parts = data, key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node[parts[-1]] = value
    try:
        GeneratorConfig.from_dict(data).validate()
    except ConfigError as e:
        _one_line_error(e)
    # the same values through the command line (--set KEY=JSON), as users type them
    argv = ["generate", "--out", str(tmp_path / "o"), "--print-config"]
    for key, value in changes:
        argv += ["--set", f"{key}={json.dumps(value, allow_nan=True)}"]
    rc = gen(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 0 and not err or rc == 2 and len(err) == 1, (rc, err)
    assert not (tmp_path / "o").exists()


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(_leaves(run_config().to_dict())), values),
                min_size=1, max_size=4))
def test_random_run_configs_validate_or_fail_in_one_line(changes):
    data = run_config().to_dict()
    for key, value in changes:
        section, _, name = key.partition(".")
        if name and isinstance(data.get(section), dict):
            data[section][name] = value
        else:
            data[section] = value
    try:
        config_from_dict(data)
    except TrainConfigError as e:
        _one_line_error(e)


@pytest.fixture(scope="module")
def bed(tmp_path_factory):
    b = make_bed(tmp_path_factory.mktemp("prop"))
    info = {"format": "stillbox", "format_version": FORMAT_VERSION, "resolutions": [64],
            "config": {},
            "counts": {"64": {"scenes": 4, "shards": 4, "frames": 20}},
            "splits": {"64": {s: (b.root / f"{s}.txt").read_text().split()
                              for s in ("train", "val", "test")}}}
    (b.root.parent / "dataset.json").write_text(json.dumps(info))
    return b


@st.composite
def mutation(draw, doc):
    """``doc`` with one random edit: a value replaced, a key deleted, or an item appended,
    somewhere along a random path."""
    doc = copy.deepcopy(doc)
    node, key = None, None
    here = doc
    while isinstance(here, (dict, list)) and here and draw(st.booleans()):
        keys = list(here) if isinstance(here, dict) else list(range(len(here)))
        node, key = here, draw(st.sampled_from(keys))
        here = here[key]
    op = draw(st.sampled_from(["replace", "replace", "delete", "append"]))
    if node is None:
        return draw(values) if op == "replace" else doc
    if op == "delete" and isinstance(node, dict):
        del node[key]
    elif op == "append" and isinstance(node[key], list):
        node[key].append(draw(values))
    else:
        node[key] = draw(values)
    return doc


@SETTINGS
@given(st.data())
def test_random_metadata_and_index_mutations(bed, data):
    target = bed.meta if data.draw(st.booleans()) else bed.root.parent / "dataset.json"
    original = target.read_text()
    mutated = data.draw(mutation(json.loads(original)))
    try:
        target.write_text(json.dumps(mutated, allow_nan=True))
        try:  # the reader, every frame
            for seq in open_resolution_root(bed.root).sequences():
                for k in range(seq.length):
                    seq.load_image(k), seq.load_depth(k)
                assert all(math.isfinite(x) for x in seq.poses.ravel())
        except DatasetError as e:
            _one_line_error(e)
        for where in (bed.root, bed.root.parent):  # verify, on the root and the dataset
            try:
                report = verify(where)
            except DatasetError as e:
                _one_line_error(e)
                continue
            for line in report.problems:
                assert "\n" not in line and "Traceback" not in line, line
    finally:
        target.write_text(original)


# ----------------------------------------------------------------------------- whole runs
# Values, split fractions and output names through a real `generate` (fake renderer): a valid
# combination runs to a complete dataset, an invalid one exits 2 with one line and writes
# nothing.

fractions = st.one_of(st.floats(-0.5, 1.5), st.sampled_from([0.0, 1.0, float("nan"),
                                                              float("inf"), 1e-300]))
names = st.one_of(st.text(st.characters(blacklist_characters="/\x00",
                                        blacklist_categories=("Cs",)), min_size=1, max_size=12),
                  st.sampled_from([" ", "-x", "..x", "a b", "é", "--out", "~", "$HOME"]))


@SETTINGS
@given(st.tuples(fractions, fractions, fractions), st.integers(-1, 5), st.integers(-1, 4),
       st.one_of(st.floats(-10, 200), st.sampled_from([float("nan"), 1e300])),
       st.sampled_from([[1.0, 3.0], [0.0, 1.0], [1e300, 1e300], [3.0, 1.0], [1.0, 1000.0]]),
       names)
def test_valid_runs_complete_and_invalid_ones_write_nothing(tmp_path_factory, capsys, split,
                                                            scenes, per_shard, fov, repeats,
                                                            name):
    base = tmp_path_factory.mktemp("run")
    out = base / name
    argv = ["generate", "--out", str(out), "--renderer", "fake", "--quiet", "--preset", "tiny",
            "--frames", "2", "--resolutions", "16", "--scenes", str(scenes),
            "--set", f"output.split_fractions={json.dumps(list(split), allow_nan=True)}",
            "--set", f"output.scenes_per_shard={per_shard}",
            "--set", f"render.hfov_deg={json.dumps(fov, allow_nan=True)}",
            "--set", f"scene.wall_texture_repeats_range={json.dumps(repeats)}"]
    rc = gen(argv)
    err = capsys.readouterr().err.strip().splitlines()
    if rc == 0:
        assert not err, err
        assert (out / "dataset.json").is_file() and (out / "16" / "train.txt").is_file()
    else:
        assert rc == 2 and len(err) == 1 and "Traceback" not in err[0], (rc, err)
        assert sorted(p.name for p in base.iterdir()) == [], "an invalid run wrote something"
