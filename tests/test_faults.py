"""Bad input to every command: one line ``PROG: error: ...``, exit code 1, no traceback, and no file
touched that the user did not ask for.

The table runs each command in this process (``main(argv)``, as the console script does), in a
fresh copy of a small sandbox: a recording, its tracks, a model identified from them, a noise
calibration and a pipeline. The sandbox is compared file by file before and after: a refused
command leaves it exactly as it was (its staging folders removed too). Signals are sent to real
subprocesses. Set OBIK_FAULTS_LOG=FILE to append each case's outcome there as a JSON line (the
tally in the branch notes); OBIK_FAULTS_ALL=1 runs the model.json cases that await the typed
``Mechanism`` parse as well.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import io
import json
import os
import pathlib
import resource
import shlex
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest

from obik_vision.io.frames import FramesFolder
from obik_vision.io.model import mechanism_from, write_model, write_noise_calibration
from obik_vision.io.tracks import write_tracks
from obik_vision.resources import CALIB_DIR
from obik_vision.sim.groundtruth import groundtruth_tracks

from .helpers import CLI_MODULES, SMALL, USER_MJCF

pytestmark = pytest.mark.slow  # end-to-end: the commands run on rendered recordings

MODULES = CLI_MODULES
RUN_ALL = bool(os.environ.get("OBIK_FAULTS_ALL"))
IS_ROOT = os.geteuid() == 0
CWD = pathlib.Path("w") / "w"  # the commands run two folders down, so that ../../x stays in the sandbox

# ---------------------------------------------------------------------------------------------
# The sandbox


@pytest.fixture(scope="module")
def template(tmp_path_factory, small_recording):
    """A pristine sandbox, built once: w/w/ holds rec/ (24 frames of paper-2r moving, 160x120),
    still/ and noisy/ (12 frames of it still, without and with depth noise), tracks.npz,
    model.json, noise.json, pipe.toml, mine.xml, file.txt, existing.rrd, full/ (a folder with a
    file)."""
    root = tmp_path_factory.mktemp("faults") / "sandbox"
    work = root / CWD
    work.mkdir(parents=True)
    folder, result = small_recording
    shutil.copytree(folder, work / "rec", ignore=shutil.ignore_patterns("segmentation"))
    meta = json.loads((work / "rec" / "meta.json").read_text())
    meta.pop("segmentation", None)
    tracks = groundtruth_tracks(result.groundtruth, FramesFolder(folder).intrinsics, 0.001, np.random.default_rng(0))
    write_tracks(work / "tracks.npz", tracks)
    from obik_vision.identify.pipeline import identify

    ident = identify(tracks, 0.001)
    assert ident.structure.kind == "chain" and len(ident.structure.joints) == 2
    write_model(work / "model.json", mechanism_from(ident, tracks, "tracks.npz"))
    write_noise_calibration(work / "noise.json", {"sigma_m": 0.001, "depth_coefficient_per_m": 0.001})
    _record_still(work / "still")
    _record_still(work / "noisy", depth_noise=True)
    cal = run_in_process("obik-calibrate-noise", ["noisy", "--out", str(root.parent / "cal.json"), "-q"], work)
    assert cal.code == 0, cal.stderr  # the noisy still scene calibrates: a full disk meets its output
    (work / "pipe.toml").write_text(PIPE)
    (work / "mine.xml").write_text(USER_MJCF)
    (work / "file.txt").write_text("a file\n")
    (work / "existing.rrd").write_bytes(b"an earlier recording")
    (work / "full").mkdir()
    (work / "full" / "keep.txt").write_text("keep me\n")
    # the tracker's compiled kernels, compiled (and cached) now: a case that fills the disk must
    # meet a full disk when it writes its output, not when numba writes its cache
    warm = run_in_process("obik-track", ["rec", "--out", str(root.parent / "warm.npz"), "--frames", "3", "-q"], work)
    assert warm.code == 0, warm.stderr
    return root


def _record_still(folder: pathlib.Path, depth_noise: bool = False) -> None:
    """12 frames of paper-2r standing still, from the noise-free simulated camera or with a D435's
    depth noise."""
    from obik_vision.io.model import read_depth_noise
    from obik_vision.io.recorder import record_simulation
    from obik_vision.sim.excitation import make_policy
    from obik_vision.sim.scene import load_scene
    from obik_vision.sim.simulator import SimulatedSource, Simulator

    noise = read_depth_noise(CALIB_DIR / "d435.json") if depth_noise else None
    sim = Simulator(load_scene("paper-2r"), **SMALL)
    try:
        policy = make_policy("still", sim, 12, np.random.default_rng(0))
        source = SimulatedSource(sim, policy, 12, depth_noise=noise, noise_rng=np.random.default_rng(0))
        record_simulation(source, folder, {"kind": "mujoco", "scene": "paper-2r"})
    finally:
        sim.close()


PIPE = textwrap.dedent(
    f"""
    name = "tiny"
    [record]
    scene = "paper-2r"
    frames = 12
    width = {SMALL["width"]}
    height = {SMALL["height"]}
    [tracks]
    method = "groundtruth"
    [identify]
    noise_mm = 1.0
    """
)


def snapshot(root: pathlib.Path) -> dict[str, str]:
    """Every path under ``root``: a digest of its content (files), ``dir`` or the link's target."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = pathlib.Path(dirpath) / name
            rel = str(p.relative_to(root))
            if p.is_symlink():
                out[rel] = "link:" + os.readlink(p)
            elif p.is_dir():
                out[rel] = "dir"
            elif not p.is_file():
                out[rel] = "special"  # a FIFO: reading it would block
            else:
                out[rel] = hashlib.sha1(p.read_bytes()).hexdigest()
    return out


@dataclass
class Outcome:
    code: int | str
    stderr: str
    seconds: float


@contextlib.contextmanager
def file_size_limit(limit: int | None):
    """Writes beyond ``limit`` bytes into any one file fail with EFBIG (as on a full disk: Python
    ignores SIGXFSZ, so the write returns the error)."""
    if limit is None:
        yield
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))


def run_in_process(prog: str, argv: list[str], cwd: pathlib.Path, fsize: int | None = None) -> Outcome:
    """``prog``'s ``main(argv)`` as its console script runs it: its exit code and stderr; an exception
    that escapes ``main`` is a traceback (code ``"traceback"``)."""
    module = importlib.import_module(MODULES[prog])
    err = io.StringIO()
    saved_cwd, saved_argv = os.getcwd(), sys.argv
    os.chdir(cwd)
    sys.argv = [prog, *argv]
    t0 = time.perf_counter()
    try:
        with (
            contextlib.redirect_stderr(err),
            contextlib.redirect_stdout(io.StringIO()),
            warnings.catch_warnings(),
            file_size_limit(fsize),
        ):
            warnings.simplefilter("default")  # shown once per place, as in a fresh process
            try:
                code = module.main(argv)
            except SystemExit as exc:  # argparse, or a command that exits
                code = exc.code if isinstance(exc.code, int) else 1
                if isinstance(exc.code, str):
                    print(exc.code, file=sys.stderr)
            except BaseException:  # noqa: BLE001 - what escapes main is what the user would see
                traceback.print_exc(file=err)
                code = "traceback"
    finally:
        os.chdir(saved_cwd)
        sys.argv = saved_argv
    return Outcome(code, err.getvalue(), time.perf_counter() - t0)


def judge(prog: str, outcome: Outcome, before: dict, after: dict) -> tuple[str, str]:
    """(category, detail): ``clean`` or what went wrong, in the issue's categories."""
    changed = sorted(k for k in before if k in after and before[k] != after[k])
    removed = sorted(k for k in before if k not in after)
    added = sorted(k for k in after if k not in before)
    partial = [k for k in added if k.endswith(".partial") or ".partial/" in k]
    if changed or removed:
        return "touched", f"changed {changed[:3]} removed {removed[:3]}"
    if partial:
        return "partial", f"left {partial[:3]}"
    if outcome.code == "traceback" or "Traceback (most recent call last)" in outcome.stderr:
        return "traceback", outcome.stderr.strip().splitlines()[-1] if outcome.stderr.strip() else ""
    if outcome.code == 0:
        return "accepted", f"exit 0, wrote {added[:3]}"
    if added:
        return "partial", f"exit {outcome.code}, left {added[:3]}"
    lines = [ln for ln in outcome.stderr.splitlines() if ln.strip()]
    # one error line, the last; before it at most the command's own warnings about other things
    # (a 3-frame recording's excitation is short, and says so)
    errors = [ln for ln in lines if ln.startswith(f"{prog}: error: ")]
    ours = all(ln.startswith(f"{prog}: ") for ln in lines)
    if outcome.code != 1 or len(errors) != 1 or lines[-1] != errors[0] or not ours:
        return "unclear", f"exit {outcome.code}: {outcome.stderr.strip()[-300:]!r}"
    return "clean", lines[-1]


# ---------------------------------------------------------------------------------------------
# Changes to the sandbox a case makes before its command runs


def edit_json(rel: str, change: Callable[[dict], object]) -> Callable[[pathlib.Path], None]:
    """Load ``rel`` (a JSON file under the working folder), let ``change`` edit it in place, write it back."""

    def setup(work: pathlib.Path) -> None:
        path = work / rel
        doc = json.loads(path.read_text())
        change(doc)
        path.write_text(json.dumps(doc))

    return setup


def as_list(rel: str) -> Callable[[pathlib.Path], None]:
    """The JSON object in ``rel`` wrapped in a list: valid JSON of the wrong kind."""

    def setup(work: pathlib.Path) -> None:
        path = work / rel
        path.write_text(json.dumps([json.loads(path.read_text())]))

    return setup


def edit_npz(rel: str, **changes) -> Callable[[pathlib.Path], None]:
    """Rewrite the .npz ``rel`` with arrays replaced (a value), or removed (``None``)."""

    def setup(work: pathlib.Path) -> None:
        path = work / rel
        with np.load(path) as npz:
            data = {k: npz[k] for k in npz.files}
        for k, v in changes.items():
            if v is None:
                data.pop(k, None)
            else:
                data[k] = v(data) if callable(v) else np.asarray(v)
        with path.open("wb") as fh:
            np.savez(fh, **data)

    return setup


def write_text(rel: str, text: str) -> Callable[[pathlib.Path], None]:
    def setup(work: pathlib.Path) -> None:
        (work / rel).parent.mkdir(parents=True, exist_ok=True)
        (work / rel).write_text(text.replace("{sb}", str(work.parents[1])))

    return setup


def pipeline(extra_top: str = "", replace: tuple[str, str] | None = None) -> Callable[[pathlib.Path], None]:
    """pipe.toml with lines put before its first section, or one setting replaced."""
    text = PIPE
    if replace:
        assert replace[0] in text, replace
        text = text.replace(*replace)
    if extra_top:
        text = text.replace('name = "tiny"\n', extra_top + "\n")
    return write_text("pipe.toml", text)


def move_into(folder: str, *names: str) -> Callable[[pathlib.Path], None]:
    def setup(work: pathlib.Path) -> None:
        (work / folder).mkdir(exist_ok=True)
        for n in names:
            shutil.move(work / n, work / folder / n)

    return setup


def read_only(rel: str) -> Callable[[pathlib.Path], None]:
    def setup(work: pathlib.Path) -> None:
        (work / rel).mkdir(exist_ok=True)
        (work / rel).chmod(0o555)

    return setup


def both(*setups: Callable[[pathlib.Path], None]) -> Callable[[pathlib.Path], None]:
    def setup(work: pathlib.Path) -> None:
        for s in setups:
            s(work)

    return setup


def _joint(doc: dict, k: int = 0) -> dict:
    return doc["joints"][k]


def _cycle(doc: dict) -> None:
    doc["joints"][0]["parent"] = doc["joints"][1]["child"]


# ---------------------------------------------------------------------------------------------
# The table


@dataclass(frozen=True)
class Case:
    id: str
    prog: str
    argv: list[str]
    expect: str = ""  # a part of the error line (what is named and why)
    setup: Callable[[pathlib.Path], None] | None = None
    fsize: int | None = None  # a file size limit standing in for a full disk
    model: bool = False  # a model.json fault: awaits the typed Mechanism parse
    non_root: bool = False  # a permission fault root does not see
    marks: tuple = field(default=())


REC = "--scene paper-2r --out out --frames 3 --width 160 --height 120 -q"
GT = "rec --out t.npz -q"
TR = "rec --out t2.npz --frames 3 -q"
ID = "tracks.npz --out idf --no-report -q"
CN = "rec --out cal.json -q"
SV = "model.json --scene paper-2r --start 0.5,0.5 --goal 0,0 --seconds 0.5 -q --out sv"
RUN = "pipe.toml --out run --no-rrd -q"
OB = "model.json rec --out ob -q"
PROC = "/proc/obik-faults"  # a place no one can write, root included
D435 = (CALIB_DIR / "d435.json").read_text()
NOISE = "obik.noise/1"
DEPTH = "obik.depthnoise/1"


def case(id: str, prog: str, argv: str, expect: str = "", setup=None, **kw) -> Case:
    """A case; ``argv`` is split as a shell would (``{PROC}`` is the unwritable place)."""
    return Case(id, prog, shlex.split(argv.replace("{PROC}", PROC)), expect, setup, **kw)


def record(id, extra, expect, setup=None, **kw):
    return case(id, "obik-record", f"{REC} {extra}", expect, setup, **kw)


def gt(id, extra, expect, setup=None, **kw):
    return case(id, "obik-gt-tracks", f"{GT} {extra}", expect, setup, **kw)


def track(id, extra, expect, setup=None, **kw):
    return case(id, "obik-track", f"{TR} {extra}", expect, setup, **kw)


def ident(id, extra, expect, setup=None, **kw):
    return case(id, "obik-identify", f"{ID} {extra}", expect, setup, **kw)


def servo(id, extra, expect, setup=None, **kw):
    return case(id, "obik-servo", f"{SV} {extra}", expect, setup, **kw)


def model(id, expect, change):
    return servo(id, "", expect, edit_json("model.json", change), model=True)


def run(id, extra, expect, setup=None, **kw):
    return case(id, "obik-run", f"{RUN} {extra}", expect, setup, **kw)


def noise_file(doc: dict | str) -> Callable[[pathlib.Path], None]:
    return write_text("n.json", doc if isinstance(doc, str) else json.dumps(doc))


def meta(change):
    return edit_json("rec/meta.json", change)


def intr(change):
    return edit_json("rec/intrinsic.json", change)


def tracks_npz(**changes):
    return edit_npz("tracks.npz", **changes)


def _set(key, value):
    return lambda d: d.update({key: value})


def _nan_at(k):
    return lambda d: np.where(np.arange(d["times"].size) == k, np.nan, d["times"])


def _servo_section(text: str):
    return pipeline(replace=("noise_mm = 1.0", f"noise_mm = 1.0\n[servo]\n{text}"))


def _model_key(path: str):
    return pipeline(replace=('scene = "paper-2r"', f'model = "{path}"'))


def truth_npz(**changes):
    return edit_npz("rec/groundtruth.npz", **changes)


def _record_key(text: str):
    return pipeline(replace=("frames = 12", f"frames = 12\n{text}"))


# fmt: off
CASES = [
    # -- obik-record: numbers (later arguments win, so "--frames -3" replaces the base's 3) -----------
    record("record-seed-negative", "--seed -1", "--seed"),
    record("record-noise-seed-negative", "--noise-seed -2", "--noise-seed"),
    record("record-seed-not-int", "--seed abc", "--seed"),
    record("record-frames-negative", "--frames -3", "--frames"),
    record("record-frames-zero", "--frames 0", "--frames"),
    record("record-width-huge", "--width 100000", "--width"),
    record("record-height-huge", "--height 100000", "--height"),
    record("record-height-zero", "--height 0", "--height"),
    record("record-width-negative", "--width -160", "--width"),
    record("record-fps-zero", "--fps 0", "--fps"),
    record("record-fps-negative", "--fps -30", "--fps"),
    record("record-fps-inf", "--fps inf", "--fps"),
    record("record-fps-nan", "--fps nan", "--fps"),
    record("record-depth-scale-zero", "--depth-scale 0", "--depth-scale"),
    record("record-depth-scale-negative", "--depth-scale -5000", "--depth-scale"),
    record("record-depth-scale-nan", "--depth-scale nan", "--depth-scale"),
    record("record-depth-scale-inf", "--depth-scale inf", "--depth-scale"),
    record("record-excitation-unknown", "--excitation wiggle", "--excitation"),
    case("record-scene-unknown", "obik-record", REC.replace("paper-2r", "crane9"), "unknown scene"),
    case("record-model-missing", "obik-record", REC.replace("--scene paper-2r", "--model none.xml"), "none.xml"),
    record("record-camera-unknown", "--camera nope", "nope"),
    # -- obik-record: outputs ---------------------------------------------------------------------
    record("record-out-under-a-file", "--out file.txt/frames", "file.txt"),
    record("record-out-in-proc", "--out {PROC}", PROC),
    record("record-out-read-only", "--out ro/frames", "ro", read_only("ro"), non_root=True),
    record("record-out-is-a-file", "--out file.txt", "file.txt"),
    record("record-out-not-empty", "--out full", "full"),
    record("record-out-cwd-overwrite", "--out . --overwrite", "."),
    record("record-out-parent-overwrite", "--out .. --overwrite", ".."),
    record("record-rrd-existing", "--rrd existing.rrd", "existing.rrd"),
    record("record-rrd-a-folder", "--rrd full", "full"),
    record("record-rrd-under-a-file", "--rrd file.txt/r.rrd", "file.txt"),
    record("record-rrd-in-proc", "--rrd {PROC}.rrd", PROC),
    record("record-rrd-is-the-out", "--rrd out", "out"),
    record("record-rrd-inside-the-out", "--rrd out/r.rrd", "out"),
    case("record-rrd-is-the-model", "obik-record",
         REC.replace("--scene paper-2r", "--model mine.xml") + " --rrd mine.xml --overwrite", "mine.xml"),
    case("record-source-is-the-out", "obik-record", "--source rec --out rec --overwrite -q", "rec"),
    case("record-out-holds-the-source", "obik-record", "--source sub/rec --out sub --overwrite -q", "sub",
         move_into("sub", "rec")),
    case("record-source-missing", "obik-record", "--source none.bag --out out -q", "none.bag"),
    record("record-full-disk", "", "out", fsize=8_000),
    # -- depth noise models (obik-record --depth-noise) ---------------------------------------------
    record("record-depth-noise-list", "--depth-noise n.json", "n.json", noise_file("[1, 2]")),
    record("record-depth-noise-schema", "--depth-noise noise.json", "noise.json"),
    record("record-depth-noise-negative-baseline", "--depth-noise n.json", "n.json",
           noise_file({"schema": DEPTH, "subpixel": 0.08, "focal_px": 380, "baseline_m": -0.05})),
    record("record-depth-noise-nan", "--depth-noise n.json", "n.json",
           noise_file(f'{{"schema": "{DEPTH}", "subpixel": NaN, "focal_px": 380, "baseline_m": 0.05}}')),
    record("record-depth-noise-string", "--depth-noise n.json", "n.json",
           noise_file({"schema": DEPTH, "subpixel": "x", "focal_px": 380, "baseline_m": 0.05})),
    # -- obik-gt-tracks ---------------------------------------------------------------------------
    gt("gt-seed-negative", "--seed -1", "--seed"),
    gt("gt-noise-negative", "--noise-mm -1", "--noise-mm"),
    gt("gt-noise-nan", "--noise-mm nan", "--noise-mm"),
    gt("gt-noise-inf", "--noise-mm inf", "--noise-mm"),
    gt("gt-out-is-an-input", "--out rec/groundtruth.npz --overwrite", "groundtruth.npz"),
    gt("gt-out-under-a-file", "--out file.txt/t.npz", "file.txt"),
    gt("gt-out-in-proc", "--out {PROC}.npz", PROC),
    gt("gt-out-read-only", "--out ro/t.npz", "ro", read_only("ro"), non_root=True),
    gt("gt-out-existing", "--out tracks.npz", "tracks.npz"),
    gt("gt-out-a-folder", "--out full --overwrite", "full"),
    gt("gt-out-a-fifo", "--out fifo --overwrite", "fifo", lambda w: os.mkfifo(w / "fifo")),
    gt("gt-rrd-is-an-input", "--rrd rec/meta.json --overwrite", "meta.json"),
    gt("gt-rrd-existing", "--rrd existing.rrd", "existing.rrd"),
    gt("gt-rrd-is-the-out", "--rrd t.npz", "t.npz"),
    gt("gt-full-disk", "", "t.npz", fsize=2_000),
    # -- frames/meta.json and intrinsic.json (read by obik-gt-tracks) -------------------------------
    gt("meta-a-list", "", "meta.json", as_list("rec/meta.json")),
    gt("meta-fps-inf", "", "fps", meta(_set("fps", float("inf")))),
    gt("meta-fps-zero", "", "fps", meta(_set("fps", 0))),
    gt("meta-fps-string", "", "fps", meta(_set("fps", "30"))),
    gt("meta-timestamps-nan", "", "timestamps", meta(lambda d: d["timestamps_s"].__setitem__(3, float("nan")))),
    gt("meta-timestamps-reversed", "", "timestamps", meta(lambda d: d["timestamps_s"].reverse())),
    gt("meta-timestamps-repeated", "", "timestamps", meta(lambda d: d["timestamps_s"].__setitem__(2, 1 / 30))),
    gt("meta-timestamps-strings", "", "timestamps", meta(lambda d: d.update(timestamps_s=[str(t) for t in range(24)]))),
    gt("meta-timestamps-missing", "", "timestamps", meta(lambda d: d.pop("timestamps_s"))),
    gt("meta-frame-count-string", "", "frame_count", meta(_set("frame_count", "24"))),
    gt("meta-frame-count-fraction", "", "frame_count", meta(_set("frame_count", 24.5))),
    gt("meta-frame-count-bool", "", "frame_count", meta(_set("frame_count", True))),
    gt("meta-frame-count-negative", "", "frame_count", meta(_set("frame_count", -1))),
    gt("meta-depth-scale-zero", "", "depth_scale", meta(_set("depth_scale", 0))),
    gt("meta-depth-scale-inf", "", "depth_scale", meta(_set("depth_scale", float("inf")))),
    gt("meta-depth-scale-list", "", "depth_scale", meta(_set("depth_scale", [5000]))),
    gt("meta-schema-other", "", "schema", meta(_set("schema", "obik.frames/9"))),
    gt("meta-not-json", "", "meta.json", write_text("rec/meta.json", "{nope")),
    gt("intrinsic-width-negative", "", "intrinsic.json", intr(_set("width", -5))),
    gt("intrinsic-width-huge", "", "intrinsic.json", intr(_set("width", 10**9))),
    gt("intrinsic-width-fraction", "", "intrinsic.json", intr(_set("width", 160.5))),
    gt("intrinsic-matrix-nan", "", "intrinsic.json", intr(lambda d: d["intrinsic_matrix"].__setitem__(6, np.nan))),
    gt("intrinsic-a-list", "", "intrinsic.json", as_list("rec/intrinsic.json")),
    gt("groundtruth-other-schema", "", "groundtruth.npz", truth_npz(schema="obik.tracks/1")),
    gt("groundtruth-times-short", "", "groundtruth.npz", truth_npz(times=lambda d: d["times"][:-1])),
    # -- obik-track -------------------------------------------------------------------------------
    track("track-max-tracks-zero", "--max-tracks 0", "--max-tracks"),
    track("track-max-tracks-negative", "--max-tracks -5", "--max-tracks"),
    track("track-min-distance-zero", "--min-distance 0", "--min-distance"),
    track("track-frames-negative", "--frames -3", "--frames"),
    track("track-frames-zero", "--frames 0", "--frames"),
    track("track-source-kind-unknown", "--source kinect", "--source"),
    track("track-depth-noise-list", "--depth-noise n.json", "n.json", noise_file("[]")),
    track("track-depth-noise-negative", "--depth-noise n.json", "n.json",
          noise_file({"schema": NOISE, "sigma_m": 0.001, "depth_coefficient_per_m": -1})),
    track("track-depth-noise-missing", "--depth-noise none.json", "none.json"),
    track("track-out-a-folder", "--out rec --overwrite", "rec"),
    track("track-rrd-is-an-input", "--rrd rec/intrinsic.json --overwrite", "intrinsic.json"),
    track("track-out-in-proc", "--out {PROC}.npz", PROC),
    track("track-out-under-a-file", "--out file.txt/t.npz", "file.txt"),
    case("track-bag-magic-only", "obik-track", "x.bag --out t2.npz -q", "x.bag", write_text("x.bag", "#ROSBAG V2.0\n")),
    case("track-bag-empty", "obik-track", "x.bag --out t2.npz -q", "x.bag", write_text("x.bag", "")),
    track("track-full-disk", "", "t2.npz", fsize=2_000),
    # -- obik-identify: numbers, noise calibrations, outputs --------------------------------------
    ident("identify-noise-negative", "--noise-mm -1", "--noise-mm"),
    ident("identify-noise-nan", "--noise-mm nan", "--noise-mm"),
    ident("identify-noise-zero", "--noise-mm 0", "--noise-mm"),
    ident("identify-noise-file-negative", "--noise n.json", "n.json", noise_file({"schema": NOISE, "sigma_m": -0.001})),
    ident("identify-noise-file-zero", "--noise n.json", "n.json", noise_file({"schema": NOISE, "sigma_m": 0})),
    ident("identify-noise-file-nan", "--noise n.json", "n.json",
          noise_file(f'{{"schema": "{NOISE}", "sigma_m": NaN}}')),
    ident("identify-noise-file-string", "--noise n.json", "n.json", noise_file({"schema": NOISE, "sigma_m": "1mm"})),
    ident("identify-noise-file-bool", "--noise n.json", "n.json", noise_file({"schema": NOISE, "sigma_m": True})),
    ident("identify-noise-file-list", "--noise n.json", "n.json", noise_file("[0.001]")),
    ident("identify-noise-file-schema", "--noise model.json", "model.json"),
    ident("identify-rrd-is-the-input", "--rrd tracks.npz", "tracks.npz"),
    ident("identify-rrd-is-the-input-overwrite", "--rrd tracks.npz --overwrite", "tracks.npz"),
    ident("identify-rrd-is-the-noise-file", "--noise noise.json --rrd noise.json --overwrite", "noise.json"),
    case("identify-out-holds-the-input", "obik-identify", "sub/tracks.npz --out sub --overwrite -q", "sub",
         move_into("sub", "tracks.npz")),
    ident("identify-out-is-the-input", "--out tracks.npz --overwrite", "tracks.npz"),
    ident("identify-out-under-a-file", "--out file.txt/idf", "file.txt"),
    ident("identify-out-in-proc", "--out {PROC}", PROC),
    ident("identify-out-read-only", "--out ro/idf", "ro", read_only("ro"), non_root=True),
    ident("identify-out-cwd", "--out . --overwrite", "."),
    ident("identify-out-symlink", "--out link --overwrite", "link", lambda w: (w / "link").symlink_to("full")),
    ident("identify-full-disk", "", "idf", fsize=3_000),
    # -- tracks.npz (read by obik-identify) ---------------------------------------------------------
    ident("tracks-meta-a-list", "", "meta", tracks_npz(meta=np.array("[1, 2]"))),
    ident("tracks-meta-not-json", "", "meta", tracks_npz(meta=np.array("{oops"))),
    ident("tracks-meta-an-array", "", "meta", tracks_npz(meta=np.zeros(3))),
    ident("tracks-times-nan", "", "times", tracks_npz(times=_nan_at(3))),
    ident("tracks-times-reversed", "", "times", tracks_npz(times=lambda d: d["times"][::-1])),
    ident("tracks-times-constant", "", "times", tracks_npz(times=lambda d: np.zeros_like(d["times"]))),
    ident("tracks-times-2d", "", "times", tracks_npz(times=lambda d: d["times"][None])),
    ident("tracks-positions-strings", "", "positions", tracks_npz(positions=lambda d: d["positions"].astype(str))),
    ident("tracks-positions-complex", "", "positions", tracks_npz(positions=lambda d: d["positions"].astype(complex))),
    ident("tracks-positions-missing", "", "positions", tracks_npz(positions=None)),
    ident("tracks-visible-float", "", "visible", tracks_npz(visible=lambda d: d["visible"].astype(float))),
    ident("tracks-image-size-three", "", "image_size", tracks_npz(image_size=[120, 160, 3])),
    ident("tracks-image-size-negative", "", "image", tracks_npz(image_size=[-120, 160])),
    ident("tracks-image-size-strings", "", "image_size", tracks_npz(image_size=["a", "b"])),
    ident("tracks-intrinsics-nan", "", "tracks.npz", tracks_npz(intrinsics=np.full((3, 3), np.nan))),
    ident("tracks-intrinsics-shape", "", "tracks.npz", tracks_npz(intrinsics=np.eye(4))),
    ident("tracks-descriptors-shape", "", "descriptors", tracks_npz(descriptors=lambda d: d["descriptors"][:, :16])),
    ident("tracks-view-track-out-of-range", "", "view_track",
          tracks_npz(view_descriptors=np.zeros((1, 32), np.uint8), view_track=[10**6])),
    ident("tracks-pixels-shape", "", "pixels", tracks_npz(pixels=lambda d: d["pixels"][..., :1])),
    ident("tracks-depth-cells-shape", "", "depth_cells",
          tracks_npz(depth_cells=lambda d: np.zeros((d["times"].size, 1, 1)), depth_cell_px=np.array(8))),
    ident("tracks-depth-cells-strings", "", "depth_cells",
          tracks_npz(depth_cells=lambda d: np.zeros((d["times"].size, 15, 20)).astype(str), depth_cell_px=np.array(8))),
    ident("tracks-depth-cell-px-zero", "", "depth_cell_px",
          tracks_npz(depth_cells=lambda d: np.zeros((d["times"].size, 15, 20)), depth_cell_px=np.array(0))),
    ident("tracks-not-a-zip", "", "tracks.npz", write_text("tracks.npz", "not a zip")),
    ident("tracks-other-schema", "", "schema", tracks_npz(schema="obik.joints/1")),
    case("tracks-a-folder", "obik-identify", "rec --out idf -q", "rec"),
    # -- obik-calibrate-noise ---------------------------------------------------------------------
    case("calibrate-moving-scene", "obik-calibrate-noise", CN, "rec"),
    case("calibrate-noise-free-scene", "obik-calibrate-noise", CN.replace("rec", "still"), "still"),
    case("calibrate-full-disk", "obik-calibrate-noise", CN.replace("rec", "noisy"), "cal.json", fsize=100),
    case("calibrate-frames-negative", "obik-calibrate-noise", f"{CN} --frames -3", "--frames"),
    case("calibrate-frames-zero", "obik-calibrate-noise", f"{CN} --frames 0", "--frames"),
    case("calibrate-out-under-a-file", "obik-calibrate-noise", f"{CN} --out file.txt/cal.json", "file.txt"),
    case("calibrate-out-in-proc", "obik-calibrate-noise", f"{CN} --out {{PROC}}.json", PROC),
    case("calibrate-out-is-an-input", "obik-calibrate-noise", f"{CN} --out rec/meta.json --overwrite", "meta.json"),
    case("calibrate-out-existing", "obik-calibrate-noise", f"{CN} --out noise.json", "noise.json"),
    case("calibrate-rrd-existing", "obik-calibrate-noise", f"{CN} --rrd existing.rrd", "existing.rrd"),
    # -- obik-servo: numbers and outputs ----------------------------------------------------------
    servo("servo-seconds-zero", "--seconds 0", "--seconds"),
    servo("servo-seconds-negative", "--seconds -1", "--seconds"),
    servo("servo-seconds-nan", "--seconds nan", "--seconds"),
    servo("servo-seconds-inf", "--seconds inf", "--seconds"),
    servo("servo-seed-negative", "--seed -1", "--seed"),
    servo("servo-noise-negative", "--noise-mm -1", "--noise-mm"),
    servo("servo-noise-nan", "--noise-mm nan", "--noise-mm"),
    servo("servo-start-nan", "--start nan,0", "--start"),
    servo("servo-goal-inf", "--goal inf,0", "--goal"),
    servo("servo-kp-nan", "--kp nan", "--kp"),
    servo("servo-limit-negative", "--limit -1", "--limit"),
    servo("servo-observer-sigma-zero", "--observer-sigma-mm 0", "--observer-sigma-mm"),
    servo("servo-bandwidth-zero", "--bandwidth-hz 0", "--bandwidth-hz"),
    servo("servo-plant-twice", "--model data.xml", "--model"),
    case("servo-goal-frame-negative", "obik-servo", SV.replace("--goal 0,0", "--goal-image rec --goal-frame -1"),
         "--goal-frame"),
    case("servo-goal-depth-scale-zero", "obik-servo",
         SV.replace("--goal 0,0", "--goal-image file.txt --goal-depth file.txt --goal-depth-scale 0"),
         "--goal-depth-scale"),
    servo("servo-rrd-is-the-model", "--rrd model.json --overwrite", "model.json"),
    servo("servo-out-under-a-file", "--out file.txt/sv", "file.txt"),
    servo("servo-out-in-proc", "--out {PROC}", PROC),
    case("servo-out-holds-the-model", "obik-servo",
         SV.replace("model.json", "sub/model.json") + " --out sub --overwrite", "sub", move_into("sub", "model.json")),
    # -- model.json (read by obik-servo); model=True: the typed Mechanism parse ----------------------
    servo("model-a-list", "", "model.json", as_list("model.json")),
    servo("model-other-schema", "", "schema", edit_json("model.json", _set("schema", "obik.model/0"))),
    model("model-no-n-keypoints", "n_keypoints", lambda d: d.pop("n_keypoints")),
    model("model-n-keypoints-string", "n_keypoints", _set("n_keypoints", "23")),
    model("model-no-pivot", "pivot_m", lambda d: _joint(d).pop("pivot_m")),
    model("model-no-sigma", "sigma_m", lambda d: d["noise"].pop("sigma_m")),
    model("model-sigma-negative", "sigma_m", lambda d: d["noise"].update(sigma_m=-0.001)),
    model("model-sigma-string", "sigma_m", lambda d: d["noise"].update(sigma_m="1mm")),
    model("model-axis-two", "axis", lambda d: _joint(d).update(axis=[0.0, 1.0])),
    model("model-axis-nan", "axis", lambda d: _joint(d).update(axis=[float("nan"), 0, 1])),
    model("model-axis-null", "axis", lambda d: _joint(d).update(axis=[None, 0, 1])),
    model("model-axis-zero", "axis", lambda d: _joint(d).update(axis=[0, 0, 0])),
    model("model-axis-string", "axis", lambda d: _joint(d).update(axis="z")),
    model("model-pivot-nan", "pivot_m", lambda d: _joint(d).update(pivot_m=[0, float("nan"), 1])),
    model("model-type-helical", "helical", lambda d: _joint(d).update(type="helical")),
    model("model-parent-cyclic", "parent", _cycle),
    model("model-parent-out-of-range", "parent", lambda d: _joint(d).update(parent=99)),
    model("model-child-negative", "child", lambda d: _joint(d).update(child=-1)),
    model("model-keypoint-out-of-range", "keypoint", lambda d: d["bodies"][1]["keypoints"].__setitem__(0, 10**6)),
    model("model-bodies-not-a-list", "bodies", _set("bodies", 5)),
    model("model-joints-not-a-list", "joints", _set("joints", {"a": 1})),
    model("model-camera-no-k", "camera", lambda d: d["camera"].pop("K")),
    model("model-reference-positions-shape", "reference_positions_m",
          lambda d: d["bodies"][1].update(reference_positions_m=[[0.0, 1.0]])),
    model("model-descriptor-not-hex", "descriptor", lambda d: d["bodies"][1]["descriptors"].__setitem__(0, "zz")),
    # -- obik-run: the pipeline's name and paths, its numbers, the run folder ------------------------
    case("run-name-climbs-out", "obik-run", "pipe.toml --no-rrd -q", "name", pipeline('name = "../../../x"')),
    case("run-name-absolute", "obik-run", "pipe.toml --no-rrd -q", "name", pipeline('name = "{sb}/abs"')),
    case("run-name-climbs-out-overwrite", "obik-run", "pipe.toml --no-rrd --overwrite -q", "name",
         both(pipeline('name = "../../x"'), write_text("../x/precious.txt", "keep me\n"))),
    case("run-name-with-slash", "obik-run", "pipe.toml --no-rrd -q", "name", pipeline('name = "a/b"')),
    case("run-name-dot", "obik-run", "pipe.toml --no-rrd --overwrite -q", "name", pipeline('name = "."')),
    case("run-name-dotdot", "obik-run", "pipe.toml --no-rrd --overwrite -q", "name", pipeline('name = ".."')),
    case("run-name-empty", "obik-run", "pipe.toml --no-rrd -q", "name", pipeline('name = ""')),
    case("run-name-not-a-string", "obik-run", "pipe.toml --no-rrd -q", "name", pipeline("name = 5")),
    run("run-model-absolute", "", "record.model", _model_key("{sb}/w/w/mine.xml")),
    run("run-model-climbs-out", "", "record.model",
        both(write_text("../../outside.xml", USER_MJCF), _model_key("../../outside.xml"))),
    run("run-depth-noise-absolute", "", "record.depth_noise",
        both(write_text("dn.json", D435), _record_key('depth_noise = "{sb}/w/w/dn.json"'))),
    run("run-noise-climbs-out", "", "identify.noise",
        both(write_text("../../n.json", json.dumps({"schema": NOISE, "sigma_m": 0.001})),
             pipeline(replace=("noise_mm = 1.0", 'noise = "../../n.json"')))),
    run("run-fps-inf", "", "record.fps", _record_key("fps = inf")),
    run("run-fps-nan", "", "record.fps", _record_key("fps = nan")),
    run("run-width-huge", "", "record.width", pipeline(replace=(f"width = {SMALL['width']}", "width = 100000"))),
    run("run-seed-negative", "", "record.seed", _record_key("seed = -1")),
    run("run-noise-mm-nan", "", "identify.noise_mm", pipeline(replace=("noise_mm = 1.0", "noise_mm = nan"))),
    run("run-servo-start-nan", "", "servo.start", _servo_section("start = [nan, 0]\ngoal = 0")),
    run("run-servo-seconds-inf", "", "servo.seconds", _servo_section("start = 0\ngoal = 0\nseconds = inf")),
    run("run-set-fps-inf", "--set record.fps=inf", "record.fps"),
    run("run-set-frames-negative", "--set record.frames=-3", "record.frames"),
    run("run-not-toml", "", "pipe.toml", write_text("pipe.toml", "[record\n")),
    case("run-pipeline-missing", "obik-run", "none.toml --out run -q", "none.toml"),
    case("run-out-holds-the-pipeline", "obik-run", "sub/pipe.toml --out sub --overwrite --no-rrd -q", "sub",
         move_into("sub", "pipe.toml")),
    run("run-out-holds-the-model", "--out sub --overwrite", "sub",
        both(move_into("sub", "mine.xml"), _model_key("sub/mine.xml"))),
    run("run-out-cwd", "--out . --overwrite", "."),
    run("run-out-under-a-file", "--out file.txt/run", "file.txt"),
    run("run-out-in-proc", "--out {PROC}", PROC),
    case("run-rrd-is-the-pipeline", "obik-run", "pipe.toml --out run --rrd pipe.toml --overwrite -q", "pipe.toml"),
    case("run-rrd-existing", "obik-run", "pipe.toml --out run --rrd existing.rrd -q", "existing.rrd"),
    # -- obik-observe ------------------------------------------------------------------------------
    case("observe-frames-zero", "obik-observe", f"{OB} --frames 0", "--frames"),
    case("observe-sigma-negative", "obik-observe", f"{OB} --sigma-mm -1", "--sigma-mm"),
    case("observe-sigma-nan", "obik-observe", f"{OB} --sigma-mm nan", "--sigma-mm"),
    case("observe-seed-negative", "obik-observe", f"{OB} --seed -1", "--seed"),
    case("observe-model-missing", "obik-observe", "none.json rec --out ob -q", "none.json"),
    case("observe-model-is-tracks", "obik-observe", "tracks.npz rec --out ob -q", "tracks.npz"),
    case("observe-source-missing", "obik-observe", "model.json nowhere --out ob -q", "nowhere"),
    case("observe-out-under-a-file", "obik-observe", "model.json rec --out file.txt/ob -q", "file.txt"),
    case("observe-out-holds-the-model", "obik-observe", "sub/model.json rec --out sub --overwrite -q", "sub",
         move_into("sub", "model.json")),
    case("observe-rrd-is-the-model", "obik-observe", f"{OB} --rrd model.json --overwrite", "model.json"),
    case("observe-out-in-proc", "obik-observe", "model.json rec --out {PROC} -q", PROC),
]
# fmt: on


def _param(case: Case):
    marks = list(case.marks)
    if case.non_root:
        marks.append(pytest.mark.skipif(IS_ROOT, reason="root writes to read-only folders"))
    return pytest.param(case, id=case.id, marks=marks)


def test_the_table_is_big_enough():
    ids = [c.id for c in CASES]
    assert len(set(ids)) == len(ids) >= 100


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_bad_input(case: Case, template, tmp_path):
    sandbox = tmp_path / "sandbox"
    shutil.copytree(template, sandbox, symlinks=True)
    work = sandbox / CWD
    if case.setup is not None:
        case.setup(work)
    before = snapshot(sandbox)
    outcome = run_in_process(case.prog, case.argv, work, case.fsize)
    after = snapshot(sandbox)
    with contextlib.suppress(OSError):  # let the next tmp_path clean-up remove what a case made read-only
        for p in sandbox.rglob("*"):
            if p.is_dir() and not p.is_symlink():
                p.chmod(0o755)
    category, detail = judge(case.prog, outcome, before, after)
    if os.environ.get("OBIK_FAULTS_LOG"):
        with open(os.environ["OBIK_FAULTS_LOG"], "a") as fh:
            fh.write(json.dumps({"id": case.id, "outcome": category, "detail": detail, "s": outcome.seconds}) + "\n")
    assert category == "clean", f"{category}: {detail}"
    assert case.expect in detail, detail


# ---------------------------------------------------------------------------------------------
# Signals: sent to real processes


def _interruptible() -> None:
    """In the child, before it runs: Ctrl-C at its default, as a terminal's foreground command has
    it. A suite started in the background (``tools/test &``, nohup) hands its children SIGINT
    ignored, and Python keeps an ignored SIGINT ignored: the command then records on to the end."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _spawn(prog: str, *args: str, cwd: pathlib.Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", MODULES[prog], *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_interruptible,
    )


def _wait_for(pattern: str, folder: pathlib.Path, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    """Until something matching ``pattern`` appears in ``folder`` (the command is at work)."""
    deadline = time.monotonic() + timeout_s
    while not list(folder.glob(pattern)):
        if proc.poll() is not None:
            pytest.fail(f"the command ended before its staging appeared: {proc.communicate()}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("its staging did not appear")
        time.sleep(0.05)


LONG_RECORD = ["--scene", "paper-2r", "--out", "frames", "--frames", "2000", "--width", "160", "--height", "120", "-q"]


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 1), (signal.SIGINT, 130)])
def test_a_signal_removes_the_staging(tmp_path, sig, code):
    proc = _spawn("obik-record", *LONG_RECORD, "--rrd", "r.rrd", cwd=tmp_path)
    _wait_for(".frames.*.partial/color/000003.png", tmp_path, proc)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    if sig == signal.SIGTERM:
        assert lines[0].startswith("obik-record: error: terminated"), lines[0]
    assert list(tmp_path.iterdir()) == [], list(tmp_path.iterdir())


def test_staging_of_a_killed_run_is_removed_by_the_next(tmp_path):
    """A run killed outright (SIGKILL, a power cut) leaves its staging; the next run of the same
    output removes it, and only it: not a live run's, not another output's."""
    dead = subprocess.Popen(["true"])
    dead.wait()
    alive = subprocess.Popen(["sleep", "60"])
    try:
        stale = tmp_path / f".frames.{dead.pid}.abcdefgh.partial"
        (stale / "color").mkdir(parents=True)
        (stale / "color" / "000000.png").write_bytes(b"half a recording")
        stale_file = tmp_path / f".frames.{dead.pid}.ijklmnop.partial"
        stale_file.write_bytes(b"")
        live = tmp_path / f".frames.{alive.pid}.abcdefgh.partial"
        live.mkdir()
        other = tmp_path / f".other.{dead.pid}.abcdefgh.partial"
        other.mkdir()
        out = run_in_process("obik-record", [*LONG_RECORD[:5], "3", *LONG_RECORD[6:]], tmp_path)
        assert out.code == 0, out.stderr
        assert not stale.exists() and not stale_file.exists() and live.is_dir() and other.is_dir()
        assert (tmp_path / "frames" / "meta.json").is_file()
    finally:
        alive.kill()
        alive.wait()


def test_sigterm_during_a_pipeline_run(tmp_path):
    (tmp_path / "pipe.toml").write_text(PIPE.replace("frames = 12", "frames = 2000"))
    proc = _spawn("obik-run", "pipe.toml", "--out", "run", "-q", cwd=tmp_path)
    _wait_for(".run.*.partial/.frames.*.partial/color/000002.png", tmp_path, proc)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "Traceback" not in stderr, stderr
    assert stderr.strip().startswith("obik-run: error: terminated") and len(stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe.toml"]


# ---------------------------------------------------------------------------------------------
# The rules behind the table, one by one


@pytest.mark.parametrize(
    "folder", ["/", "..", ".", str(pathlib.Path.home()), str(pathlib.Path(__file__).resolve().parents[1])]
)
def test_an_output_folder_never_replaces_what_holds_the_user_or_the_program(folder, tmp_path, monkeypatch):
    from obik_vision.errors import InputError
    from obik_vision.io.common import check_output_dir

    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="holds|root of the file system"):
        check_output_dir(folder, overwrite=True)


def test_a_stage_that_raises_keeps_the_run_and_says_why(tmp_path, monkeypatch):
    """A bug in a stage (any exception) ends the run as a failed stage does: run.json says which
    stage and why, with the traceback; the line on stderr is one line; exit code 1."""
    from obik_vision.cli import record

    def broken(*args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setattr(record, "record_scene", broken)
    (tmp_path / "pipe.toml").write_text(PIPE)
    out = run_in_process("obik-run", ["pipe.toml", "--out", "run", "--no-rrd", "-q"], tmp_path)
    assert out.code == 1, out.stderr
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("obik-run: error: stage record failed: RuntimeError: a bug"), line
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["status"] == "failed" and run["stages"]["record"]["status"] == "failed"
    assert "RuntimeError: a bug" in run["stages"]["record"]["traceback"]


def test_a_full_disk_inside_a_stage_is_a_failed_stage(tmp_path, monkeypatch):
    import errno

    from obik_vision.cli import gt_tracks

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", "tracks.npz")

    monkeypatch.setattr(gt_tracks, "write_groundtruth_tracks", full)
    (tmp_path / "pipe.toml").write_text(PIPE.replace("frames = 12", "frames = 3"))
    out = run_in_process("obik-run", ["pipe.toml", "--out", "run", "--no-rrd", "-q"], tmp_path)
    assert out.code == 1, out.stderr
    assert "stage tracks failed: tracks.npz: No space left on device" in out.stderr
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert [s["status"] for s in run["stages"].values()] == ["done", "failed", "not run", "not in pipeline"]


def test_noise_calibration_refuses_tracks_that_do_not_scatter():
    """The issue's recording: 35 of 184 tracks move, the 149 others stand still in a noise-free
    simulated camera; the median scatter is 1e-17 m, which is no camera's noise."""
    from obik_vision.camera import CameraIntrinsics
    from obik_vision.errors import InputError
    from obik_vision.tracking.noise_calibration import calibrate_noise
    from obik_vision.tracks import Tracks

    rng = np.random.default_rng(0)
    n, t = 184, 20
    positions = np.repeat(rng.uniform(-0.3, 0.3, (n, 1, 3)) + [0, 0, 1.5], t, axis=1)
    positions[:35] += np.cumsum(rng.normal(0, 0.01, (35, t, 3)), axis=1)  # the moving ones
    positions[35:] += rng.normal(0, 1e-17, (n - 35, t, 3))
    tracks = Tracks(
        positions,
        np.ones((n, t), bool),
        np.zeros((n, t, 2), np.float32),
        np.arange(t) / 30.0,
        np.zeros((n, 32), np.uint8),
        CameraIntrinsics(160, 120, 100.0, 100.0, 79.5, 59.5),
    )
    with pytest.raises(InputError, match=r"do not scatter .* 35 of 184 tracks move"):
        calibrate_noise(tracks)
    positions[35:] += rng.normal(0, 1e-3, (n - 35, t, 3))  # a camera's noise: calibrated
    assert calibrate_noise(tracks).sigma_m == pytest.approx(1e-3, rel=0.2)


def test_rrd_is_staged_under_a_name_of_its_own(tmp_path):
    """Two recordings of the same .rrd at once do not share a staging file (the name holds the
    process id and a random part)."""
    from obik_vision.viz.rerun_viz import Viz

    a, b = Viz(rrd=str(tmp_path / "r.rrd")), Viz(rrd=str(tmp_path / "r.rrd"))
    try:
        assert a.staging_path != b.staging_path and a.staging_path.name.startswith(f".r.rrd.{os.getpid()}.")
    finally:
        a.close(success=False)
        b.close(success=False)
    assert list(tmp_path.iterdir()) == []
