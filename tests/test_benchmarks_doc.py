"""tools/benchmarks_doc.py: docs/benchmarks.md from the benchmarks' JSON, whatever is there."""

from __future__ import annotations

import importlib.util
import json
import math
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def doc():
    spec = importlib.util.spec_from_file_location("benchmarks_doc", ROOT / "tools" / "benchmarks_doc.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # (its dataclasses look their module up)
    spec.loader.exec_module(module)
    yield module
    del sys.modules[spec.name]


META = {"commit": "0123456789abcdef", "dirty": False, "date": "2026-01-02T03:04:05+00:00", "command": "x", "seconds": 9}


def _scores(n=2, units="deg"):
    return {
        "units": [units] * n,
        "final": [0.01] * n,
        "last2s_max": [0.1] * n,
        "overshoot": [1.0] * n,
        "settle_s": [4.2, math.inf][:n] + [1.0] * (n - 2),
        "converged": True,
    }


def _track_row(scene, seed, ok=True):
    return {
        "scene": scene,
        "seed": seed,
        "tracks": 500,
        "purity": 0.996,
        "median_drift_mm": 0.0,
        "moving_drift_mm": 0.6,
        "median_length": 50.0,
        "covered": {"link1": 0.83, "link2": 0.94},
        "reid_fraction": 0.63,
        "tracks_per_frame": 250.0,
        "bodies_ok": ok,
        "structure_ok": ok,
        "ari": 1.0,
        "n_bodies": 3,
        "n_bodies_true": 3,
        "rmse": [0.001, 0.002],
        "observed": [1.0, 0.9],
        "joint_types": ["revolute", "prismatic"],
        "sigma_mm": 0.2,
    }


IDENTIFY = {
    "paper": {"seeds": 100, "clustering_exact": 100, "structure_right": 100, "failures": 0},
    "d435": {
        "seeds": 100,
        "clustering_exact": 100,
        "structure_right": 100,
        "rmse": [0.005, 0.011],
        "bound": [0.0047, 0.0107],
        "failures": 0,
    },
    "fig6": {
        str(mm): {
            f"joint{j}": {
                "rmse": 1e-3 * mm,
                "bound": 1e-3 * mm,
                "closed_form": 8e-3 * mm,
                "offset_free": 7e-4 * mm,
                "crb": 7e-4 * mm,
            }
            for j in range(2)
        }
        for mm in (0.0, 1.0, 20.0)
    },
    "mechanisms": {
        "rp": {
            "seeds": 20,
            "all_right": 20,
            "joints": [
                {"type": "revolute", "rmse": 1e-3, "bound": 1e-3, "offset_free": 8e-4, "crb": 8e-4},
                {"type": "prismatic", "rmse": 5e-4, "bound": 5e-4, "offset_free": 4e-4, "crb": 4e-4},
            ],
        }
    },
    "speed": {
        "identify_s": 6.0,
        "peak_mb": 450.0,
        "pairs_s": 0.8,
        "floor_s": 19.0,
        "bodies": 4,
        "kind": "chain",
        "joints": ["revolute", "revolute", "prismatic"],
        "ratio_pairs_to_floor": 0.04,
    },
    "meta": META,
}
TRACK = {
    "quality": [_track_row("paper-2r", 0), _track_row("3r", 0)],
    "joints": [_track_row("paper-2r", s, ok=s != 1) for s in range(3)] + [{**_track_row("3r", 0, False), "error": "x"}],
    "d435": [_track_row("paper-2r", s) for s in range(2)],
    "speed": {
        "ms_per_frame": 5.2,
        "fps": 192.0,
        "floor_ms_per_frame": 3.8,
        "ratio_to_floor": 1.39,
        "live_tracks": 305.0,
    },
    "meta": META,
}
_FIG7 = {
    "final_deg": [0.0, 0.0],
    "last2s_max_deg": [0.0, 0.0],
    "overshoot_deg": [1.0, 0.4],
    "settle_1deg_s": [4.2, math.inf],
    "settle_3deg_s": [2.7, 2.3],
    "mapping": [0, 1],
}
SERVO = {
    "servo": {"0.0": _FIG7, "5.0": _FIG7},
    "mechanisms": {
        "rp": {
            **_scores(2),
            "units": ["deg", "mm"],
            "mapping": [0, 1],
            "sign": [-1.0, 1.0],
            "truth": [0, 1],
            "truth_sign": [-1.0, 1.0],
            "clarity": [9.0, 9.0],
            "mapping_right": True,
            "start": [0, 0],
            "goal": [1, 1],
        }
    },
    "wrong_matches": {"1.0": {"rms_clean": [0.058, 0.136], "rms_wrong": [0.069, 0.197], "ratio": [1.19, 1.45]}},
    "occlusion": {
        "link2": {
            "joints_missing": ["body0-body1"],
            "frames_hidden": 30,
            "missing_frames": [0, 30],
            "max_command_hidden": 0.0,
            "integrator_change_hidden": [0.0],
            **_scores(),
        }
    },
    "latency": {
        "keypoints": 102,
        "no wrong matches": {"ms_per_frame": 0.6, "floor_ms": 0.07, "ratio": 9.0, "calls": {"svd": 3.0}},
        "paper-2r_ms_per_frame": 0.64,
    },
    "image": {
        "paper-2r": {
            "goal": {"find_s": 0.6, "keypoints_found": [200, 13, 24], "support": [[13, 3]], "goal_error": [0.0, -0.3]},
            "keypoints": {"0.0": _scores(), "1.0": _scores()},
            "image_tracking": {
                **_scores(),
                "observed_fraction": 1.0,
                "front_ms_median": 2.9,
                "front_ms_p90": 4.1,
                "front_cpu_ms_median": 2.9,
                "front_cpu_ms_p90": 4.1,
                "observer_ms_median": 1.27,
                "mapping": [0, 1],
            },
            "bodies": 3,
            "image_occlusion": {"link2": {"missing_hidden": [0, 30], "missing_after": [0, 2], **_scores()}},
            "other_cases": [
                {"seed": 1, "start_deg": [45.0, 45.0], "refused": "a link not found"},
                {"seed": 1, "start_deg": [45.0, -45.0], "goal_error": [0.0, 0.1], **_scores(), "mapping": [0, 1]},
            ],
        },
        "3r": {"bodies": 4, "structure": "chain", "refused": "no"},
        "rp": {
            "bodies": 3,
            "structure": "chain",
            "goal": {"find_s": 1.0, "keypoints_found": [1, 2, 3], "support": [], "goal_error": [0.1, 0.3]},
            **_scores(),
        },
    },
    "outside": {"seed": 33, "bodies": 3, "structure": "chain", **_scores(2), "units": ["mm", "deg"], "stop": None},
}


def _write(folder: pathlib.Path, name: str, data: dict) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(json.dumps(data))


OBSERVE = {
    "scenes": [
        {
            "scene": "paper-2r",
            "frames": 300,
            "bodies": 3,
            "structure": "chain",
            "tracks_sigma_mm": 0.63,
            "joints": [
                {
                    "name": "camera-body2",
                    "type": "revolute",
                    "sim_joint": 0,
                    "rmse": 0.044,
                    "offset_free": 0.044,
                    "bound": 0.031,
                    "ratio": 1.43,
                    "ratio_offset_free": 1.43,
                    "coverage": 1.0,
                    "unit": "deg",
                },
                {"name": "body2-body1", "type": "revolute", "sim_joint": -1},
            ],
            "latency_ms": {
                "median": 7.2,
                "p99": 13.7,
                "max": 17.2,
                "first_frame": 228.0,
                "floor_median": 1.0,
                "ratio_median_to_floor": 7.2,
            },
        }
    ],
}


_GENERAL_FIGURES = {
    "cases": 2,
    "excitation_ok": 2,
    "right": 1,
    "right_fraction": 0.5,
    "errors": 0,
    "median_tracks_per_moving_body": 6.5,
    "median_purity": 0.95,
    "median_moving_drift_mm": 0.7,
    "median_rmse_over_bound": 1.1,
}
GENERAL = {
    "summary": {"all": _GENERAL_FIGURES, "links_ge_12px": {"cases": 0}},
    "cases": [
        {
            "seed": 2,
            "size": [320, 240],
            "kind": "chain",
            "joint_types": ["revolute"],
            "textures": ["checker"],
            "min_link_px": 12.1,
            "swing_over_wanted": [2.4],
            "tracks_per_moving_body": {"link1": 6.6},
            "purity": 1.0,
            "n_bodies": 1,
            "n_bodies_true": 2,
            "bodies_ok": False,
            "structure_ok": False,
            "notes": ["a region moving with 55 tracks only"],
        },
        {
            "seed": 7,
            "size": [640, 360],
            "kind": "chain",
            "joint_types": ["prismatic"],
            "min_link_px": 35.5,
            "error": "identify: too few points",
            "bodies_ok": False,
            "structure_ok": False,
        },
    ],
}
_ROBUST_GROUP = {"n": 5, "right": 4, "undecided": 1, "wrong": 0, "worst_ratio": 1.48}
ROBUST = {
    "summary": {
        "outliers": {"0.0": _ROBUST_GROUP, "0.2": _ROBUST_GROUP},
        "noise": {"0.5": _ROBUST_GROUP, "None": _ROBUST_GROUP, "types_same": {"same": 5, "of": 5}},
    },
    "cases": [
        {
            "section": "outliers",
            "scene": "gantry",
            "fraction": 0.2,
            "factor": 1.0,
            "right": False,
            "wrong": False,
            "undecided": "body 3's points do not move as one",
        },
        {"section": "noise", "scene": "rp", "fraction": 0.0, "factor": 0.5, "right": True},
    ],
}


def test_every_section_renders(doc, tmp_path):
    bench = tmp_path / "bench"
    _write(bench, "identify.json", IDENTIFY)
    _write(bench, "track.json", TRACK)
    _write(bench, "servo.json", SERVO)
    _write(bench, "observe.json", {**OBSERVE, "meta": META})
    _write(bench, "general.json", {**GENERAL, "meta": META})
    _write(bench, "robust.json", {**ROBUST, "meta": META})
    text, problems = doc.build(bench, ROOT / "docs" / "benchmark-notes.md")
    assert problems == []
    assert "not recognised" not in text and "Not measured" not in text
    assert "commit 0123456789" in text  # the run it came from
    assert "`.venv/bin/python tools/bench_servo.py`" in text  # servo's JSON records no command: the one that writes it
    assert "not settled" in text  # an infinite settling time
    assert "1 (3/3 bodies)" in text and "0 (3/3 bodies; x)" in text  # failed seeds named
    assert "## Measured by hand" in text  # the notes' own sections at the end
    assert "1.43 (1.43)" in text and "no simulator joint" in text  # the observe benchmark's table
    assert "| 1 (50%) |" in text and "wrong: a region moving with 55 tracks only" in text  # general's, with its note
    assert "| 20% | 4 of 5 | 1 | 0 | 1.48 |" in text and "body 3's points do not move as one" in text  # robust's


def test_missing_and_unknown_are_named(doc, tmp_path):
    bench = tmp_path / "bench"
    _write(bench, "identify-speed.json", {"speed": IDENTIFY["speed"], "meta": META})
    _write(bench, "servo.json", {"latency": [1, 2], "new_section": {}})
    text, problems = doc.build(bench, tmp_path / "no-notes.md")
    assert any("track.json: missing" in p for p in problems)
    assert any("'fig6': not in" in p and "--only fig6" in p for p in problems)
    assert any("'latency': layout not recognised" in p for p in problems)
    assert any("'new_section' is not one this script renders" in p for p in problems)
    assert "### Speed" in text and "6.00 s" in text  # what is there is still written


def test_newest_file_wins(doc, tmp_path):
    bench = tmp_path / "bench"
    old = {**IDENTIFY, "meta": {**META, "date": "2026-01-01T00:00:00+00:00"}}
    new = {"speed": {**IDENTIFY["speed"], "identify_s": 1.5}, "meta": {**META, "date": "2026-02-01T00:00:00+00:00"}}
    _write(bench, "identify.json", old)
    _write(bench, "identify-speed.json", new)
    text, _ = doc.build(bench, tmp_path / "no-notes.md")
    assert "1.50 s" in text and "6.00 s" not in text
