"""rerun logging: one :class:`Viz` per command run, on shared timelines and entity paths.

Entity layout (later stages extend it)::

    world                         ViewCoordinates RDF (the camera frame is the world), static
    world/camera                  Pinhole of the colour camera, static
    world/camera/rgb              colour image (JPEG-compressed)
    world/camera/depth            depth image, metres
    world/camera/keypoints/<set>  2D keypoints on the image
    world/keypoints/<set>         3D keypoints, coloured by body
    world/bodies/<name>           body frames
    plot/joints/<unit>/<joint>/true        the simulator's joint values (unit: deg or mm)
    plot/joints/<unit>/<joint>/estimated   the identified joint the evaluation pairs with it,
                                           in the simulator's sign and zero (obik-run)
    plot/joint_error/<unit>/<joint>        estimated - true, degrees wrapped to (-180, 180]
    plot/identified/<unit>/<joint>         the identified joint values (obik-identify)
    plot/commands/<actuator>               the excitation's actuator inputs
    plot/tracks/{live,lost,reidentified}   track counts per frame (obik-track)
    plot/servo/<unit>/<joint>/{estimate,goal}, plot/servo_error/<unit>/<joint> (wrapped),
    plot/servo_inputs/actuator<a>          a servo run
    report                                 the identification report (Markdown)
    run                                    obik-run's summary (Markdown)

Every plot's entities share one unit, named in the path, so that a view over one path shows
one unit. Timelines: ``frame`` (sequence) and ``time`` (seconds of the recording); obik-run
logs its servo stage on ``servo_frame`` and ``servo_time``, a run of its own after the
recording, and on ``frame`` and ``time`` too, so that the default timeline shows it.
"""

from __future__ import annotations

import copy
import pathlib
import uuid

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from obik_vision.camera import CameraIntrinsics, RGBDFrame
from obik_vision.io.common import StagedFile
from obik_vision.viz.series import JointPair, joint_unit, shown, shown_error

APP_ID = "obik-vision"
# a joint's identified values as a wide light band, the simulator's as a thin dark line in it
# (series are drawn in path order: .../estimated under .../true)
TRUE_COLOUR = [40, 40, 40]
ESTIMATE_COLOUR = [31, 119, 180]
ESTIMATE_BAND = [120, 175, 230]
ESTIMATE_WIDTH = 6.0
GOAL_COLOUR = [214, 39, 40]
DEFAULT_TIMELINES = ("frame", "time")


def body_colours(n: int) -> np.ndarray:
    """(n, 3) uint8 distinct colours, one per body index (golden-angle hues)."""
    hues = (np.arange(n) * 0.381966) % 1.0
    h6 = hues * 6.0
    c = np.stack([np.abs(h6 - 3) - 1, 2 - np.abs(h6 - 2), 2 - np.abs(h6 - 4)], axis=1)
    return (np.clip(c, 0, 1) * 200 + 40).astype(np.uint8)


def track_colours(ids: np.ndarray) -> np.ndarray:
    """(K, 3) uint8 a stable colour per track id."""
    h6 = ((np.asarray(ids) * 0.618034) % 1.0) * 6.0
    c = np.stack([np.abs(h6 - 3) - 1, 2 - np.abs(h6 - 2), 2 - np.abs(h6 - 4)], axis=-1)
    return (np.clip(c, 0, 1) * 215 + 40).astype(np.uint8).reshape(-1, 3)


class Viz:
    """A rerun recording, or a no-op when no viewer flag was given.

    Parameters
    ----------
    rrd : path, optional
        Save the recording there; it appears only when :meth:`close` is called on success.
    spawn : bool
        Start a viewer and stream to it.
    connect : str, optional
        Stream to a running viewer at this gRPC URL (``""`` for the default).
    name : str
        Recording name (the command).
    app_id : str
        rerun application id: the viewer keeps one blueprint per application.
    """

    def __init__(
        self,
        rrd: str | None = None,
        spawn: bool = False,
        connect: str | None = None,
        name: str = "",
        app_id: str = APP_ID,
    ) -> None:
        self.enabled = bool(rrd or spawn or connect is not None)
        self._rrd = pathlib.Path(rrd) if rrd else None
        self._tmp: pathlib.Path | None = None
        self._staging: StagedFile | None = None
        self._owner = True
        self._timelines: tuple[tuple[str, str], ...] = (DEFAULT_TIMELINES,)
        self._images = True
        self._styled: set[str] = set()  # series whose style is logged (shared by the parts)
        self.rec: rr.RecordingStream | None = None
        if not self.enabled:
            return
        self.rec = rr.RecordingStream(app_id, recording_id=str(uuid.uuid4()))
        if name:
            self.rec.send_recording_name(name)
        sinks = []
        if self._rrd is not None:
            # written to a staging file of its own beside the .rrd, renamed into place when complete
            self._staging = StagedFile(self._rrd)
            self._tmp = self._staging.tmp
            sinks.append(rr.FileSink(str(self._tmp)))
        if spawn:
            rr.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        elif connect is not None:
            sinks.append(rr.GrpcSink(connect) if connect else rr.GrpcSink())
        self.rec.set_sinks(*sinks)
        self.rec.log("world", rr.ViewCoordinates.RDF, static=True)

    # -- lifecycle -------------------------------------------------------------------------------
    @property
    def staging_path(self) -> pathlib.Path | None:
        """Where the recording is written until it is complete (None: no ``--rrd``)."""
        return self._tmp

    def part(
        self,
        frame_timeline: str = "frame",
        time_timeline: str = "time",
        images: bool = True,
        also_default: bool = False,
    ) -> Viz:
        """The same recording for one stage of a larger run, on the given timelines.

        Closing the part (a stage's ``with`` block ending) leaves the recording open; the
        timeline cursors are reset so that a stage does not inherit the previous one's frame.
        ``images=False``: :meth:`frame` only sets the time (an earlier stage logged the images).
        ``also_default``: log on ``frame`` and ``time`` as well (a view follows the timeline
        the viewer shows, and it opens on ``frame``).
        """
        part = copy.copy(self)
        part._owner = False
        own = (frame_timeline, time_timeline)
        part._timelines = (own, DEFAULT_TIMELINES) if also_default and own != DEFAULT_TIMELINES else (own,)
        part._images = images
        if self.rec is not None:
            self.rec.reset_time()
        return part

    def close(self, success: bool = True) -> None:
        """Flush; move the ``.rrd`` into place on success, delete it otherwise."""
        if self.rec is None or not self._owner:
            return
        self.rec.flush()
        self.rec.disconnect()
        self.rec = None
        if self._staging is not None:
            staging, self._staging = self._staging, None
            if success and self._tmp.exists():
                staging.commit()
            else:
                staging.discard()

    def __enter__(self) -> Viz:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(success=exc_type is None)

    # -- logging ---------------------------------------------------------------------------------
    def set_frame(self, index: int, time_s: float) -> None:
        if self.rec is None:
            return
        for frames, seconds in self._timelines:
            self.rec.set_time(frames, sequence=int(index))
            self.rec.set_time(seconds, duration=float(time_s))

    def camera(self, intrinsics: CameraIntrinsics) -> None:
        """The colour camera's pinhole model at ``world/camera`` (static)."""
        if self.rec is None:
            return
        self.rec.log(
            "world/camera",
            rr.Pinhole(
                image_from_camera=intrinsics.K,
                resolution=[intrinsics.width, intrinsics.height],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=0.3,
            ),
            static=True,
        )

    def frame(self, frame: RGBDFrame) -> None:
        """Colour and depth of one frame, on its timelines."""
        if self.rec is None:
            return
        self.set_frame(frame.index, frame.time_s)
        if not self._images:
            return
        self.rec.log("world/camera/rgb", rr.Image(frame.rgb).compress(jpeg_quality=90))
        self.rec.log("world/camera/depth", rr.DepthImage(np.nan_to_num(frame.depth_m, nan=0.0), meter=1.0))

    def keypoints(
        self,
        name: str,
        points_cam: np.ndarray,
        pixels: np.ndarray,
        visible: np.ndarray,
        body: np.ndarray | None = None,
    ) -> None:
        """Keypoints of one frame in 3D and on the image; ``body`` (N,) colours them.

        Parameters
        ----------
        points_cam : (N, 3) float, metres, camera frame
        pixels : (N, 2) float, pixels
        visible : (N,) bool; only visible keypoints are drawn
        body : (N,) int, optional
        """
        if self.rec is None:
            return
        ids = np.flatnonzero(visible)
        colours = body_colours(int(body.max()) + 1)[body[ids]] if body is not None and len(body) else None
        self.rec.log(
            f"world/keypoints/{name}",
            rr.Points3D(points_cam[ids], colors=colours, radii=0.006, keypoint_ids=ids),
        )
        self.rec.log(
            f"world/camera/keypoints/{name}",
            rr.Points2D(pixels[ids], colors=colours, radii=3.0, keypoint_ids=ids),
        )

    def body_poses(self, names: tuple[str, ...], T_cam_from_body: np.ndarray) -> None:
        """Body frames of one frame; ``T_cam_from_body`` (B, 4, 4)."""
        if self.rec is None:
            return
        for name, T in zip(names, T_cam_from_body):
            self.rec.log(
                f"world/bodies/{name}",
                rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
                rr.TransformAxes3D(0.08),
            )

    def series(self, path: str, times_s: np.ndarray, values: np.ndarray, names: tuple[str, ...]) -> None:
        """Whole time series at once: ``values`` (T, K), one entity ``path/<name>`` per column.
        Frames without a value are sent as NaN: the plot shows a gap there, not a straight line
        across (seen in the web viewer)."""
        if self.rec is None:
            return
        frames = np.arange(len(times_s))
        indexes = []
        for frame_timeline, time_timeline in self._timelines:
            indexes += [
                rr.TimeColumn(frame_timeline, sequence=frames),
                rr.TimeColumn(time_timeline, duration=np.asarray(times_s, float)),
            ]
        for k, name in enumerate(names):
            col = np.asarray(values[:, k], float)
            col = np.where(np.isfinite(col), col, np.nan)
            self.rec.send_columns(f"{path}/{name}", indexes=indexes, columns=rr.Scalars.columns(scalars=col))

    def _style(self, path: str, name: str, colour: list[int] | None = None, width: float | None = None) -> None:
        """The legend name (and colour, line width) of the series at ``path``, logged once (static)."""
        if path in self._styled:
            return
        self._styled.add(path)
        self.rec.log(path, rr.SeriesLines(names=name, colors=colour, widths=width), static=True)

    def joint_truth(self, times_s: np.ndarray, values: np.ndarray, names, types) -> None:
        """The simulator's joint values ``values`` (T, J), radians or metres, shown in degrees
        (unwrapped) or mm at ``plot/joints/<unit>/<name>/true``."""
        if self.rec is None:
            return
        for j, (name, joint_type) in enumerate(zip(names, types)):
            path = f"plot/joints/{joint_unit(joint_type)[1]}/{name}"
            self._style(f"{path}/true", f"{name} (simulator)", TRUE_COLOUR)
            self.series(path, times_s, shown(values[:, j], joint_type)[:, None], ("true",))

    def joint_pairs(self, times_s: np.ndarray, pairs: list[JointPair]) -> None:
        """Each identified joint beside the simulator joint it is (see
        :func:`obik_vision.viz.series.paired_joints`), and their wrapped difference."""
        if self.rec is None:
            return
        for p in pairs:
            path = f"plot/joints/{p.unit}/{p.name}"
            self._style(f"{path}/estimated", f"identified {p.identified}", ESTIMATE_BAND, ESTIMATE_WIDTH)
            self.series(path, times_s, p.estimated[:, None], ("estimated",))
            errors = f"plot/joint_error/{p.unit}"
            self._style(f"{errors}/{p.name}", f"{p.name} ({p.identified})")
            self.series(errors, times_s, p.error[:, None], (p.name,))

    def identification(self, ident, tracks, names: list[str]) -> None:
        """Identification results: keypoints coloured by body, body frames, joint axes per frame,
        joint values as time series, and the report text."""
        if self.rec is None:
            return
        labels = ident.clustering.labels
        n_bodies = ident.clustering.n_bodies
        colours = body_colours(n_bodies + 1)
        T = ident.poses.T_cam_from_ref
        joints = ident.structure.joints
        for k in range(tracks.n_frames):
            self.set_frame(k, float(tracks.times[k]))
            vis = tracks.visible[:, k] & (labels >= 0)
            ids = np.flatnonzero(vis)
            self.rec.log(
                "world/identified/keypoints",
                rr.Points3D(tracks.positions[ids, k], colors=colours[labels[ids]], radii=0.006, keypoint_ids=ids),
            )
            self.rec.log(
                "world/camera/keypoints/identified",
                rr.Points2D(tracks.pixels[ids, k], colors=colours[labels[ids]], radii=3.0, keypoint_ids=ids),
            )
            for b in range(n_bodies):
                if ident.poses.valid[k, b]:
                    self.rec.log(
                        f"world/identified/bodies/body{b}",
                        rr.Transform3D(translation=T[k, b, :3, 3], mat3x3=T[k, b, :3, :3]),
                        rr.TransformAxes3D(0.06),
                    )
            origins, vectors, labels_j = [], [], []
            for jt, name in zip(joints, names):
                M = np.eye(4) if jt.parent == 0 else T[k, jt.parent - 1]
                if not np.isfinite(M).all():
                    continue
                axis = M[:3, :3] @ jt.axis
                if jt.type == "revolute":
                    origin = M[:3, :3] @ jt.pivot + M[:3, 3]
                else:
                    child = ident.poses.reference[jt.child - 1]
                    centre = np.nanmean(child, axis=0)
                    Mc = T[k, jt.child - 1]
                    origin = Mc[:3, :3] @ centre + Mc[:3, 3] if np.isfinite(Mc).all() else M[:3, :3] @ centre + M[:3, 3]
                origins.append(origin - 0.1 * axis)
                vectors.append(0.2 * axis)
                labels_j.append(f"{name} ({jt.type})")
            if origins:
                self.rec.log(
                    "world/identified/joints",
                    rr.Arrows3D(origins=origins, vectors=vectors, labels=labels_j, colors=[255, 200, 0], radii=0.004),
                )
        traj = ident.trajectory
        for j, (jt, name) in enumerate(zip(joints, names)):
            values = shown(traj.values[:, j], jt.type)[:, None]
            self.series(f"plot/identified/{joint_unit(jt.type)[1]}", traj.times, values, (name,))

    def tracked(self, tf, trails: dict) -> None:
        """Live tracks on the image (coloured by id, with recent trails), lost and re-identified
        tracks marked, and the tracks' 3D points; ``trails`` maps id to (k, 2) recent pixels."""
        if self.rec is None:
            return
        colours = track_colours(tf.ids)
        self.rec.log("world/camera/tracks/live", rr.Points2D(tf.pixels, colors=colours, radii=2.0, keypoint_ids=tf.ids))
        strips = [t for t in trails.values() if len(t) > 1]
        if strips:
            ids = np.array([i for i, t in trails.items() if len(t) > 1])
            self.rec.log("world/camera/tracks/trails", rr.LineStrips2D(strips, colors=track_colours(ids), radii=0.7))
        self.rec.log(
            "world/camera/tracks/reidentified",
            rr.Points2D(tf.pixels[tf.reidentified], colors=[0, 255, 0], radii=6.0),
        )
        self.rec.log("world/camera/tracks/born", rr.Points2D(tf.pixels[tf.born], colors=[255, 255, 255], radii=1.0))
        ok = np.isfinite(tf.points_cam).all(axis=1)
        self.rec.log("world/tracks", rr.Points3D(tf.points_cam[ok], colors=colours[ok], radii=0.003))
        self.rec.log("plot/tracks/live", rr.Scalars(float(len(tf.ids))))
        self.rec.log("plot/tracks/lost", rr.Scalars(float(len(tf.lost))))
        self.rec.log("plot/tracks/reidentified", rr.Scalars(float(tf.reidentified.sum())))

    def servo_step(self, names, types, estimate: np.ndarray, goal: np.ndarray, command: np.ndarray) -> None:
        """One control step: estimated and goal joint values (SI, shown in degrees or mm; an
        angle's estimate on the goal's turn, as the error is), the error goal - estimate
        (degrees wrapped to (-180, 180]), the actuator inputs."""
        if self.rec is None:
            return
        for name, joint_type, e, g in zip(names, types, estimate, goal):
            factor, unit = joint_unit(joint_type)
            path = f"plot/servo/{unit}/{name}"
            self._style(f"{path}/estimate", f"{name} estimate", ESTIMATE_COLOUR)
            self._style(f"{path}/goal", f"{name} goal", GOAL_COLOUR)
            error = shown_error(np.array([g - e], float), joint_type)[0]
            self.rec.log(f"{path}/estimate", rr.Scalars(factor * float(g) - float(error)))
            self.rec.log(f"{path}/goal", rr.Scalars(factor * float(g)))
            self.rec.log(f"plot/servo_error/{unit}/{name}", rr.Scalars(float(error)))
        for a, u in enumerate(command):
            self.rec.log(f"plot/servo_inputs/actuator{a}", rr.Scalars(float(u)))

    def observed(self, mechanism, kinematics, observed, intrinsics: CameraIntrinsics) -> None:
        """One frame of obik-observe: the model's keypoints found (image and 3D, coloured by
        body), the bodies' poses, the joint axes where the joint values put them, the joint
        values (degrees or millimetres) and the frame's latency."""
        if self.rec is None:
            return
        pts = observed.points_cam
        seen = np.isfinite(pts).all(axis=1)
        pixels = np.full((len(pts), 2), np.nan)
        pixels[seen] = intrinsics.project(pts[seen])
        body = np.where(mechanism.keypoint_body >= 0, mechanism.keypoint_body, 0)
        self.keypoints("model", pts, pixels, seen, body)
        obs = observed.observation
        posed = np.isfinite(obs.T_cam_from_ref).all(axis=(1, 2))
        self.body_poses(tuple(f"body{b}" for b in np.flatnonzero(posed)), obs.T_cam_from_ref[posed])
        theta = np.where(obs.observed, obs.joint_values, np.nan)
        for j, jt in enumerate(mechanism.joints):
            path = f"world/joints/{jt.name}"
            if not obs.observed[j]:
                self.rec.log(path, rr.Clear(recursive=False))
                continue
            axis, point = kinematics.joint_axis_at(np.nan_to_num(theta), j)
            self.rec.log(path, rr.Arrows3D(origins=[point - 0.1 * axis], vectors=[0.2 * axis], labels=[jt.name]))
            factor, unit = joint_unit(jt.type)
            self.rec.log(f"plot/observed/{unit}/{jt.name}", rr.Scalars(factor * float(obs.joint_values[j])))
        self.rec.log("plot/latency_ms", rr.Scalars(1000.0 * observed.latency_s))

    def document(self, path: str, markdown: str) -> None:
        """A static Markdown document (a report)."""
        if self.rec is None:
            return
        self.rec.log(path, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)

    def run_layout(
        self, joints: list[tuple[str, str]], servo: bool, image_tracks: bool, mechanism: np.ndarray | None = None
    ) -> None:
        """Send obik-run's blueprint (see :func:`run_blueprint`) as the active and default one."""
        if self.rec is None:
            return
        blueprint = run_blueprint(joints, servo, image_tracks, mechanism)
        self.rec.send_blueprint(blueprint, make_active=True, make_default=True)


def _eye(points: np.ndarray) -> rrb.EyeControls3D:
    """A 3D eye on the mechanism: looking at the centre of its keypoints ``points`` (N, 3),
    camera frame) from above the camera's shoulder, at 1.8 times their extent (the radius
    that a view of about 60 degrees fits), so that the mechanism fills the view, not the depth
    behind it (the camera frame is RDF: up is -y)."""
    finite = points[np.isfinite(points).all(axis=1)]
    centre = np.median(finite, axis=0)
    extent = max(float(np.percentile(np.linalg.norm(finite - centre, axis=1), 95)), 0.05)
    direction = np.array([-0.35, -0.45, -1.0])
    position = centre + 1.8 * extent * direction / np.linalg.norm(direction)
    return rrb.EyeControls3D(position=position, look_target=centre, eye_up=[0.0, -1.0, 0.0])


def _plot(origin: str, name: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop))


def run_blueprint(
    joints: list[tuple[str, str]], servo: bool, image_tracks: bool, mechanism: np.ndarray | None = None
) -> rrb.Blueprint:
    """obik-run's blueprint, read at a glance.

    Left: the image with the tracks, and the 3D scene centred on ``mechanism`` (keypoints,
    (N, 3) in the camera frame; the viewer's own fit when None) with the back-projected depth
    hidden (it would fill the view; the viewer can show it). Middle: one plot per simulator
    joint ``joints`` ((name, type), model order), its true and identified values in one unit;
    the identification's error per unit; the track counts (``image_tracks``). Right: the servo
    run per unit (``servo``), then the run summary, the report and the excitation inputs.
    """
    units = list(dict.fromkeys(joint_unit(t)[1] for _, t in joints))
    middle: list[rrb.View] = [
        _plot(f"plot/joints/{joint_unit(t)[1]}/{name}", f"{name} ({joint_unit(t)[1]}): simulator and identified")
        for name, t in joints
    ]
    middle += [_plot(f"plot/joint_error/{u}", f"identified - simulator ({u})") for u in units]
    if image_tracks:
        middle.append(_plot("plot/tracks", "tracks (count): live, lost, re-identified"))
    right: list[rrb.View | rrb.Container] = []
    if servo:
        right += [_plot(f"plot/servo/{u}", f"servo: estimate and goal ({u})") for u in units]
        right += [_plot(f"plot/servo_error/{u}", f"servo: goal - estimate ({u})") for u in units]
        right.append(_plot("plot/servo_inputs", "servo: actuator inputs"))
    right.append(
        rrb.Tabs(
            rrb.TextDocumentView(origin="run", name="run summary"),
            rrb.TextDocumentView(origin="report", name="identification report"),
            _plot("plot/commands", "excitation: actuator inputs"),
            rrb.Spatial2DView(origin="world/camera/depth", name="depth"),
            name="documents",
        )
    )
    left = rrb.Vertical(
        rrb.Spatial2DView(
            origin="world/camera",
            contents=["+ $origin/**", "- $origin/depth"],
            name="image: keypoints by body, tracks",
        ),
        rrb.Spatial3DView(
            origin="world",
            name="3D: keypoints by body, body frames, joint axes",
            overrides={"world/camera/depth": rrb.EntityBehavior(visible=False)},
            eye_controls=None if mechanism is None else _eye(mechanism),
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, rrb.Vertical(*middle), rrb.Vertical(*right), column_shares=[2, 1.3, 1.3]),
        # the views take the window: the blueprint and selection panels open on a click
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="frame", state="collapsed"),
    )


def _figure(value) -> str:
    """One of run.json's figures as text: numbers with their unit (from the key), lists joined."""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return ", ".join(_figure(v) for v in value)
    if isinstance(value, dict) and set(value) == {"name", "type"}:
        return f"{value['name']} ({value['type']})"
    return str(value)


def _figure_rows(key: str, value) -> list[tuple[str, str]]:
    """(label, text) rows of one figure; nested tables flattened into ``a / b`` labels, a unit
    suffix of the key (``_deg``, ``_mm``) moved to the value."""
    if isinstance(value, dict) and set(value) != {"name", "type"}:
        label = key.replace("_", " ")
        return [(f"{label} / {k}", v) for sub, val in value.items() for k, v in _figure_rows(sub, val)]
    for suffix in ("_deg", "_mm"):
        if key.endswith(suffix) and isinstance(value, int | float):
            return [(key.removesuffix(suffix).replace("_", " "), f"{_figure(value)} {suffix[1:]}")]
    return [(key.replace("_", " "), _figure(value))]


def run_summary_markdown(summary: dict) -> str:
    """run.json in words: a table of the stages, one of their figures, and their commands."""
    lines = [
        f"# obik-run {summary['pipeline']}: {summary['status']}",
        "",
        f"total {summary['seconds']:g} s",
        "",
        "| stage | status | seconds |",
        "|---|---|---|",
    ]
    stages = summary["stages"]
    lines += [f"| {name} | {st['status']} | {st.get('seconds', '')} |" for name, st in stages.items()]
    lines += ["", "| stage | figure | value |", "|---|---|---|"]
    skip = {"status", "seconds", "command", "traceback"}
    for name, st in stages.items():
        for key, value in st.items():
            if key not in skip:
                lines += [f"| {name} | {label} | {text} |" for label, text in _figure_rows(key, value)]
    lines += ["", "Each stage's command:", ""]
    lines += [f"- {name}: `{st['command']}`" for name, st in stages.items() if "command" in st]
    return "\n".join(lines) + "\n"
