"""The package carries its own files: scenes, textures, pipelines and camera models are found
through importlib.resources from any folder, and a wheel (a non-editable install) holds them all."""

from __future__ import annotations

import importlib.resources
import os
import pathlib
import shutil
import subprocess
import sys
import zipfile

import pytest

from obik_vision.errors import InputError
from obik_vision.io.model import read_depth_noise
from obik_vision.io.pipeline import read_pipeline
from obik_vision.resources import CALIB_DIR, DATA_DIR, PIPELINES_DIR, SCENES_DIR, shipped_names, user_file
from obik_vision.sim.scene import load_scene, scene_names

REPO = pathlib.Path(__file__).resolve().parents[1]


def _shipped_files() -> list[str]:
    """Every file under obik_vision/data, relative to the package (as a wheel names them)."""
    root = importlib.resources.files("obik_vision")
    found, todo = [], [root / "data"]
    while todo:
        for item in todo.pop().iterdir():
            if item.is_dir():
                todo.append(item)
            else:
                found.append(str(pathlib.Path(str(item)).relative_to(pathlib.Path(str(root)))))
    return sorted(found)


def test_the_data_folder_is_the_packages_own():
    assert DATA_DIR == pathlib.Path(str(importlib.resources.files("obik_vision") / "data"))
    assert {p.parent for p in (SCENES_DIR, PIPELINES_DIR, CALIB_DIR)} == {DATA_DIR}


def test_every_shipped_file_is_used(monkeypatch, tmp_path):
    """From a folder that is not the repository's: every scene loads (its includes and textures
    found), every pipeline reads (its relative paths found), every camera model reads."""
    monkeypatch.chdir(tmp_path)
    assert scene_names() == ["3r", "gantry", "paper-2r", "rp", "tree"]
    for name in scene_names():
        assert load_scene(name).keypoint_local.shape[0] > 0
    assert set(shipped_names("pipelines")) >= {"paper-2r", "paper-2r-image", "paper-2r-d435", *scene_names()}
    for name in shipped_names("pipelines"):
        assert read_pipeline(user_file("pipelines", name)).name == name
    assert shipped_names("calib") == ["d435"]
    assert read_depth_noise(user_file("calib", "d435")).coefficient_per_m > 0
    textures = {f for f in _shipped_files() if f.endswith(".png")}
    assert len(textures) == 8  # every texture common-assets.xml names (a missing one fails load_scene)


@pytest.mark.parametrize(
    "kind, text, shipped",
    [
        ("calib", "d435", CALIB_DIR / "d435.json"),
        ("calib", "d435.json", CALIB_DIR / "d435.json"),
        ("calib", "calib/d435.json", CALIB_DIR / "d435.json"),
        ("pipelines", "paper-2r", PIPELINES_DIR / "paper-2r.toml"),
        ("pipelines", "pipelines/paper-2r.toml", PIPELINES_DIR / "paper-2r.toml"),  # as the repo's docs wrote it
    ],
)
def test_a_shipped_file_is_named_from_any_folder(monkeypatch, tmp_path, kind, text, shipped):
    monkeypatch.chdir(tmp_path)
    assert user_file(kind, text) == shipped


def test_a_path_that_exists_is_the_users_file(monkeypatch, tmp_path):
    """A user's own calib/d435.json beside them wins over the shipped one of that name."""
    (tmp_path / "calib").mkdir()
    (tmp_path / "calib" / "d435.json").write_text("{}")
    monkeypatch.chdir(tmp_path)
    assert user_file("calib", "calib/d435.json") == pathlib.Path("calib/d435.json")


def test_a_folder_of_a_shipped_name_does_not_hide_it(monkeypatch, tmp_path):
    (tmp_path / "paper-2r").mkdir()
    (tmp_path / "runs").mkdir()
    monkeypatch.chdir(tmp_path)
    assert user_file("pipelines", "paper-2r") == PIPELINES_DIR / "paper-2r.toml"
    assert user_file("pipelines", "runs") == pathlib.Path("runs")  # its reader says it is not a file


@pytest.mark.parametrize("text", ["d999", "other/d435.json", "/nowhere/calib/d435.json", "pipelines/d435.json"])
def test_a_name_that_is_neither_is_refused_in_one_line(monkeypatch, tmp_path, text):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match=rf"^{text}: not found, and not one of obik-vision's calib \(d435\)$"):
        user_file("calib", text)


@pytest.mark.slow
def test_a_wheel_holds_every_shipped_file_and_runs_from_any_folder(tmp_path):
    """A wheel built from the checkout holds every file of obik_vision/data, and installed as
    files (not editable) it records a scene with the D435 model from a folder outside the repo."""
    # built from a copy: setuptools writes build/ and *.egg-info beside the sources it builds
    src = tmp_path / "src"
    shutil.copytree(REPO / "obik_vision", src / "obik_vision", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(REPO / name, src / name)
    wheels = tmp_path / "wheels"
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels), str(src)],
        capture_output=True,
        text=True,
    )
    assert built.returncode == 0, built.stderr
    (wheel,) = wheels.glob("obik_vision-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [f for f in _shipped_files() if f"obik_vision/{f}" not in names]
    assert not missing, f"not in the wheel: {missing}"

    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    argv = "--scene paper-2r --frames 3 --width 160 --height 120 --depth-noise d435 --out rec -q".split()
    code = "import sys, obik_vision, obik_vision.cli.record as r; print(obik_vision.__file__); sys.exit(r.main())"
    proc = subprocess.run([sys.executable, "-c", code, *argv], cwd=work, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == str(site / "obik_vision" / "__init__.py")  # the wheel's, not the checkout's
    assert len(list((work / "rec" / "color").iterdir())) == 3


def test_every_dependency_is_bounded_and_the_pins_are_inside_the_bounds():
    """Every requirement has a lower and an upper bound, and the versions the suite runs on
    (tools/constraints.txt, and what is installed) satisfy them."""
    import importlib.metadata
    import tomllib

    from packaging.requirements import Requirement

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    pins = dict(
        line.split("==")
        for line in (REPO / "tools" / "constraints.txt").read_text().splitlines()
        if line and not line.startswith("#")
    )
    pins = {k.lower(): v for k, v in pins.items()}
    extras = [r for group in project["optional-dependencies"].values() for r in group]
    for req in map(Requirement, [*project["dependencies"], *extras]):
        ops = {spec.operator for spec in req.specifier}
        assert {">=", "<"} <= ops, f"{req}: needs a lower and an upper bound"
        assert req.specifier.contains(pins[req.name.lower()]), f"{req}: pinned {pins[req.name.lower()]}"
        try:
            installed = importlib.metadata.version(req.name)
        except importlib.metadata.PackageNotFoundError:  # an optional extra this machine lacks
            assert req.name in {Requirement(r).name for r in extras}, f"{req}: a dependency that is not installed"
            continue
        assert req.specifier.contains(installed), f"{req}: installed"
