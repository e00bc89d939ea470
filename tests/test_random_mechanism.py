"""Random mechanisms: they load, vary as promised, render, and the camera effects act."""

import numpy as np
import pytest

from obik_vision.errors import SceneError
from obik_vision.sim.excitation import ConstantInputs
from obik_vision.sim.random_mechanism import FILL_RANGE, LENGTH_RANGE_M, RESOLUTIONS, generate
from obik_vision.sim.scene import load_scene
from obik_vision.sim.simulator import CameraEffects, SimulatedSource, Simulator

from .helpers import write

SEEDS = range(12)


@pytest.fixture(scope="module")
def mechanisms():
    return [generate(s) for s in SEEDS]


def test_same_seed_same_mechanism():
    assert generate(3).xml == generate(3).xml
    assert generate(3).xml != generate(4).xml


def test_mechanisms_load_with_their_joints(mechanisms, tmp_path):
    for m in mechanisms:
        scene = load_scene(model_file=write(tmp_path / f"m{m.seed}.xml", m.xml))
        assert [j.name for j in scene.joints] == list(m.joint_names)
        assert [j.type for j in scene.joints] == list(m.joint_types)
        assert len(scene.actuator_names) == len(m.links)  # an actuator on every joint
        for j, link in zip(scene.joints, m.links):
            if link.joint_range is None:
                assert j.range is None
            else:
                np.testing.assert_allclose(j.range, link.joint_range, rtol=1e-5)
        assert 1 <= len(m.links) <= 4
        assert (m.width, m.height) in RESOLUTIONS
        assert FILL_RANGE[0] <= m.fill <= FILL_RANGE[1]
        for link in m.links:
            assert LENGTH_RANGE_M[0] <= link.length_m <= LENGTH_RANGE_M[1]
            assert link.width_m <= link.length_m


def test_the_seeds_vary_what_the_issue_lists(mechanisms):
    types = {t for m in mechanisms for t in m.joint_types}
    assert types == {"revolute", "prismatic"}
    assert any(len(set(m.joint_types)) == 2 for m in mechanisms)  # mixed in one mechanism
    assert {m.kind for m in mechanisms} == {"chain", "tree"}
    assert {len(m.links) for m in mechanisms} >= {1, 2, 3, 4}
    assert len({link.texture for m in mechanisms for link in m.links}) >= 3
    assert {m.shadows for m in mechanisms} == {True, False}
    assert {m.gravity for m in mechanisms} == {True, False}
    assert {m.actuator for m in mechanisms} == {"motor", "position"}
    assert len({(m.width, m.height) for m in mechanisms}) == 2
    assert any(m.effects.exposure_s > 0 for m in mechanisms) and any(m.effects.auto_exposure_ev for m in mechanisms)
    widths = np.concatenate([m.link_widths_px for m in mechanisms])
    assert widths.min() < 12 < widths.max()  # thin and thick in the image


def test_the_camera_sees_the_mechanism_at_its_fill(tmp_path):
    m = generate(1)
    scene = load_scene(model_file=write(tmp_path / "m.xml", m.xml))
    sim = Simulator(scene, 160, 120)
    _, _, ids = sim.render(segmentation=True)
    rows, cols = np.nonzero(np.isin(ids, [scene.body_names.index(k.name) for k in m.links]))
    assert len(rows) > 0
    span = max(np.ptp(cols) / 160, np.ptp(rows) / 120)
    assert span <= 1.0 and span >= 0.2 * m.fill  # the home pose spans part of its motion's box
    sim.close()


def test_camera_effects_noise_blur_and_auto_exposure(tmp_path):
    # a weightless motor-driven one: a constant torque keeps its links turning faster and faster
    m = next(m for m in map(generate, range(40)) if m.actuator == "motor" and not m.gravity)
    scene = load_scene(model_file=write(tmp_path / "m.xml", m.xml))
    sim = Simulator(scene, 160, 120)
    still = ConstantInputs(np.zeros(scene.model.nu))

    def frames(effects, policy=still, n=4):
        src = SimulatedSource(sim, policy, n, effects=effects, noise_rng=np.random.default_rng(0))
        return [s.frame.rgb.astype(float) for s in src.samples()]

    ideal = frames(CameraEffects())
    noisy = frames(CameraEffects(noise_std=3.0))
    resid = noisy[1] - ideal[1]
    assert 1.5 < resid.std() < 6.0 and abs(resid.mean()) < 0.5
    ae = frames(CameraEffects(auto_exposure_ev=0.75), n=6)
    means = [f.mean() / ideal[0].mean() for f in ae]
    assert means[0] > 1.3  # starts bright, then steps down towards the ideal
    assert np.all(np.diff(means) <= 1e-6) and abs(means[-1] - 1) < 0.15
    push = ConstantInputs(np.full(scene.model.nu, 0.5 * scene.model.actuator_ctrlrange[:, 1].max()))
    sharp = frames(CameraEffects(), push, 6)
    blurred = frames(CameraEffects(exposure_s=0.02), push, 6)
    edges = [np.abs(np.diff(f.mean(axis=2), axis=1)).sum() for f in (sharp[-1], blurred[-1])]
    assert edges[1] < edges[0]  # motion blur smooths the moving link's edges
    np.testing.assert_array_equal(blurred[0], sharp[0])  # at rest: nothing to blur
    sim.close()


def test_camera_effects_text_round_trip_and_errors():
    e = CameraEffects(noise_std=2.5, exposure_s=0.008, auto_exposure_ev=-0.5)
    assert CameraEffects.from_text(e.as_text(), "x.xml") == e
    with pytest.raises(SceneError, match="x.xml: unknown camera effect 'gamma'"):
        CameraEffects.from_text("gamma=2", "x.xml")
    with pytest.raises(SceneError, match="not a number"):
        CameraEffects.from_text("noise_std=loud", "x.xml")
