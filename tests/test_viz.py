"""The rerun view without a browser: obik-run's blueprint (views, one unit per plot, the depth
cloud hidden, the 3D eye on the mechanism), what the logging methods send (units, wrapped errors,
timelines), the joints paired as the evaluation pairs them, and the run summary's table."""

from __future__ import annotations

import numpy as np
import pytest
import rerun.blueprint as rrb

from obik_vision.evaluate import evaluate_identification, joint_pairs
from obik_vision.identify.pipeline import identify
from obik_vision.io.frames import FramesFolder
from obik_vision.io.model import joint_names
from obik_vision.sim.groundtruth import groundtruth_tracks
from obik_vision.sim.scene import load_scene
from obik_vision.viz.rerun_viz import Viz, run_blueprint, run_summary_markdown
from obik_vision.viz.series import paired_joints, shown, wrap_deg

UNITS = ("deg", "mm")
JOINTS = [("shoulder", "revolute"), ("slide", "prismatic")]


def _views(item) -> list:
    """Every view under a blueprint or container, depth first."""
    if isinstance(item, rrb.Blueprint):
        return _views(item.root_container)
    if isinstance(item, rrb.View):
        return [item]
    return [v for child in item.contents for v in _views(child)]


def _path_units(path: str) -> set[str]:
    return {u for u in UNITS if u in str(path).split("/")}


@pytest.fixture(scope="module")
def blueprint():
    mechanism = np.array([[0.0, 0.0, 1.5], [0.3, 0.0, 1.5], [0.3, 0.1, 1.6], [np.nan, np.nan, np.nan]])
    return run_blueprint(JOINTS, servo=True, image_tracks=True, mechanism=mechanism), mechanism


def test_every_plot_shows_one_unit_named_in_its_title(blueprint):
    views = _views(blueprint[0])
    plots = [v for v in views if isinstance(v, rrb.TimeSeriesView)]
    assert plots
    for view in plots:
        origin_units = _path_units(view.origin)
        title_units = {u for u in UNITS if f"({u})" in view.name}
        assert len(origin_units) <= 1 and origin_units == title_units, (view.origin, view.name)
    # a plot per simulator joint, and the error, servo estimate and servo error plots per unit
    for name, unit in (("shoulder", "deg"), ("slide", "mm")):
        assert any(v.origin == f"plot/joints/{unit}/{name}" for v in plots)
        for group in ("joint_error", "servo", "servo_error"):
            assert any(v.origin == f"plot/{group}/{unit}" for v in plots), (group, unit)
    assert any(v.origin == "plot/tracks" for v in plots)


def test_3d_view_hides_the_depth_cloud_and_looks_at_the_mechanism(blueprint):
    bp, mechanism = blueprint
    (view,) = [v for v in _views(bp) if isinstance(v, rrb.Spatial3DView)]
    behaviour = view.visualizer_overrides["world/camera/depth"]
    assert isinstance(behaviour, rrb.EntityBehavior)
    assert not behaviour.visible.as_arrow_array()[0].as_py()
    eye = view.properties["EyeControls3D"]
    target = eye.look_target.as_arrow_array().to_pylist()[0]
    np.testing.assert_allclose(target, np.median(mechanism[:3], axis=0))
    position = np.array(eye.position.as_arrow_array().to_pylist()[0])
    assert 0.1 < np.linalg.norm(position - target) < 2.0  # near the mechanism, not the whole depth


def test_layout_without_servo_or_image_tracks():
    views = _views(run_blueprint(JOINTS[:1], servo=False, image_tracks=False))
    origins = {str(v.origin) for v in views}
    assert not any(o.startswith("plot/servo") for o in origins) and "plot/tracks" not in origins
    assert {"run", "report", "world", "world/camera"} <= origins
    assert not any(isinstance(v, rrb.Spatial3DView) and "EyeControls3D" in v.properties for v in views)


class _Stream:
    """What a Viz sends: every scalar logged, by entity path, and the timelines set."""

    def __init__(self) -> None:
        self.scalars: dict[str, list[float]] = {}
        self.timelines: set[str] = set()
        self.column_timelines: dict[str, set[str]] = {}

    def log(self, path, *archetypes, static=False) -> None:
        for a in archetypes:
            if type(a).__name__ == "Scalars":
                self.scalars.setdefault(path, []).extend(a.scalars.as_arrow_array().to_pylist())

    def set_time(self, timeline, **_) -> None:
        self.timelines.add(timeline)

    def reset_time(self) -> None:
        self.timelines.clear()

    def send_columns(self, path, indexes, columns) -> None:
        self.column_timelines[path] = {c.timeline_name() for c in indexes}
        values = [c for c in columns][0].as_arrow_array().to_pylist()
        self.scalars.setdefault(path, []).extend(v[0] if isinstance(v, list) else v for v in values)


def _viz() -> tuple[Viz, _Stream]:
    viz = Viz()
    stream = _Stream()
    viz.rec = stream
    return viz, stream


def test_servo_steps_in_degrees_with_wrapped_errors_on_the_default_timeline_too():
    viz, stream = _viz()
    part = viz.part("servo_frame", "servo_time", also_default=True)
    part.set_frame(0, 0.0)
    # the estimate a turn away from the goal (the issue's -6.28 rad): an error of 0.01 degree
    goal, estimate = np.array([-np.pi / 4, 0.1]), np.array([-np.pi / 4 + 2 * np.pi + np.radians(0.01), 0.1])
    part.servo_step(("a", "b"), ("revolute", "prismatic"), estimate, goal, np.array([0.5]))
    assert stream.timelines == {"servo_frame", "servo_time", "frame", "time"}
    assert stream.scalars["plot/servo/deg/a/goal"] == [pytest.approx(-45.0)]
    assert stream.scalars["plot/servo_error/deg/a"] == [pytest.approx(-0.01)]
    assert stream.scalars["plot/servo/deg/a/estimate"] == [pytest.approx(-44.99)]  # on the goal's turn
    assert stream.scalars["plot/servo/mm/b/estimate"] == [pytest.approx(100.0)]
    assert stream.scalars["plot/servo_inputs/actuator0"] == [0.5]
    for path in stream.scalars:
        assert len(_path_units(path)) <= 1, path


def test_wrap_and_unwrap():
    np.testing.assert_allclose(
        wrap_deg([180.0, -180.0, 540.0, -359.9, np.degrees(-6.28)]), [180, 180, 180, 0.1, 0.18], atol=0.01
    )
    assert np.isnan(wrap_deg([np.nan])[0])
    turning = np.radians(np.array([170.0, 179.0, -172.0, np.nan, -150.0]))  # through +-180 and a gap
    np.testing.assert_allclose(shown(turning, "revolute"), [170, 179, 188, np.nan, 210])
    np.testing.assert_allclose(shown(np.array([0.01, 0.02]), "prismatic"), [10.0, 20.0])


def test_identified_joints_paired_with_the_simulator_as_the_evaluation_pairs_them(small_recording):
    folder, result = small_recording
    gt = result.groundtruth
    scene = load_scene("paper-2r")
    tracks = groundtruth_tracks(gt, FramesFolder(folder).intrinsics, 0.001, np.random.default_rng(0))
    ident = identify(tracks, 0.001)
    pairs = joint_pairs(ident, gt, scene)
    assert [t for t, _, _ in pairs] == list(range(len(scene.joints)))
    shown_pairs = paired_joints(ident, gt, joint_names(ident), pairs)
    score = evaluate_identification(ident, gt, scene)
    viz, stream = _viz()
    viz.joint_truth(gt.times, gt.joint_values, gt.joint_names, gt.joint_types)
    viz.joint_pairs(gt.times, shown_pairs)
    for p, rmse in zip(shown_pairs, score.joint_rmse):
        assert p.name in gt.joint_names and p.unit == "deg"
        # the wrapped error is the evaluation's: its RMS is the RMSE run.json reports
        np.testing.assert_allclose(np.sqrt(np.nanmean(p.error**2)), np.degrees(rmse), rtol=1e-9)
        # the estimate on the truth's turn, in its sign and zero: within a few noise-sized degrees
        assert np.nanmax(np.abs(p.estimated - p.true)) < 5.0
        logged = np.array(stream.scalars[f"plot/joints/deg/{p.name}/estimated"])
        np.testing.assert_allclose(logged, p.estimated)  # NaN where not observed: a gap
        assert stream.column_timelines[f"plot/joints/deg/{p.name}/true"] == {"frame", "time"}


def test_run_summary_is_a_table_of_numbers_with_units():
    summary = {
        "pipeline": "p",
        "status": "complete",
        "seconds": 12.5,
        "stages": {
            "identify": {
                "status": "done",
                "seconds": 3.2,
                "command": "obik-identify tracks.npz",
                "joints": [{"name": "camera-body0", "type": "revolute"}],
                "vs_simulator": {"joint_rmse": {"shoulder_deg": 0.1054}},
            },
            "servo": {"status": "skipped", "reason": "no joints"},
        },
    }
    text = run_summary_markdown(summary)
    assert "| identify | vs simulator / joint rmse / shoulder | 0.1054 deg |" in text
    assert "| identify | joints | camera-body0 (revolute) |" in text
    assert "| servo | skipped |  |" in text and "`obik-identify tracks.npz`" in text
    assert "{" not in text  # no raw JSON
