"""docs/benchmarks.md from the benchmarks' JSON and the fixed notes beside it.

    .venv/bin/python tools/bench_identify.py     # each writes runs/bench/<name>.json
    .venv/bin/python tools/bench_track.py        # (--only SECTION: runs/bench/<name>-SECTION.json)
    .venv/bin/python tools/bench_servo.py
    .venv/bin/python tools/benchmarks_doc.py     # -> docs/benchmarks.md

Reads runs/bench/{identify,track,servo,general,robust,observe}.json and the per-section files ``--only`` writes
(identify-speed.json, ...); for each section it takes the newest file that has it (by the date
recorded in its ``meta``, else the file's time) and says which run that was (commit, date,
command) where the JSON records it. Each section becomes a table with the command that produces
it, followed by its fixed notes from docs/benchmark-notes.md (what the figures mean and what was
measured by hand). A missing file or section, or one whose layout this script does not know, is
named in the document and on stderr, and the rest is still written.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import pathlib
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass

ROOT = pathlib.Path(__file__).resolve().parents[1]
PY = ".venv/bin/python"


# -- formatting --------------------------------------------------------------------------------


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out + [""]


def _num(v, spec: str = ".2f") -> str:
    if v is None:
        return "-"
    if spec == "d":
        return str(int(v))
    v = float(v)
    if math.isnan(v):
        return "-"
    if math.isinf(v):
        return "not settled" if v > 0 else "-inf"
    return format(v, spec)


def _pct(fraction) -> str:
    text = _num(None if fraction is None else 100 * float(fraction), ".1f")
    return text if text == "-" else text + "%"


def _join(values, spec: str = ".2f", sep: str = " / ") -> str:
    return sep.join(_num(v, spec) for v in values)


def _ratio(a, b) -> str:
    return _num(a / b) if a is not None and b and not math.isnan(b) else "-"


def _deg(rad) -> float:
    return math.degrees(rad) if rad is not None else float("nan")


def _si(value, joint_type: str) -> str:
    """A joint quantity in rad or m as deg (3 decimals) or mm."""
    if value is None or math.isnan(value):
        return "-"
    return f"{math.degrees(value):.3f}" if joint_type == "revolute" else f"{1000 * value:.3f}"


def _unit(joint_type: str) -> str:
    return "deg" if joint_type == "revolute" else "mm"


def _units_line(values, types, spec_deg=".3f", spec_mm=".2f") -> str:
    """Values in rad or m per joint type, as ``0.054 / 0.124 deg`` or ``0.014 deg / 0.09 mm``."""
    parts = [
        f"{math.degrees(v):{spec_deg}}" if t == "revolute" else f"{1000 * v:{spec_mm}}" for v, t in zip(values, types)
    ]
    units = [_unit(t) for t in types]
    if len(set(units)) == 1:
        return " / ".join(parts) + f" {units[0]}"
    return " / ".join(f"{p} {u}" for p, u in zip(parts, units))


def _mm_label(key: str) -> str:
    v = float(key)
    return "0" if v == 0 else f"{v:g} mm"


def _rms(values) -> float:
    vals = [v for v in values if v is not None and not math.isnan(v)]
    return math.sqrt(sum(v * v for v in vals) / len(vals)) if vals else float("nan")


def _median(values) -> float:
    vals = sorted(v for v in values if v is not None and not math.isnan(v))
    if not vals:
        return float("nan")
    n = len(vals)
    return vals[n // 2] if n % 2 else 0.5 * (vals[n // 2 - 1] + vals[n // 2])


def _settle(values) -> str:
    """Settling times: ``4.2 / 2.7 s``, or ``4.2 s / not settled``."""
    cells = [_num(v, ".1f") for v in values]
    if all(c[0].isdigit() for c in cells):
        return " / ".join(cells) + " s"
    return " / ".join(c + " s" if c[0].isdigit() else c for c in cells)


def _signed(values, spec: str = "+.2f") -> str:
    return " / ".join(_num(v, spec) for v in values)


# -- identification (tools/bench_identify.py) ---------------------------------------------------


def identify_paper(d: dict) -> list[str]:
    return _table(
        ["noise seeds", "clustering exact (ARI 1.0, 3 bodies)", "structure right", "failures"],
        [[d["seeds"], f"{d['clustering_exact']}/{d['seeds']}", f"{d['structure_right']}/{d['seeds']}", d["failures"]]],
    )


def identify_d435(d: dict) -> list[str]:
    rm = [_deg(v) for v in d["rmse"]]
    bd = [_deg(v) for v in d["bound"]]
    return _table(
        ["noise seeds", "clustering exact", "bodies and structure right", "joint RMSE (deg)", "bound", "ratio"],
        [
            [
                d["seeds"],
                f"{d['clustering_exact']}/{d['seeds']}",
                f"{d['structure_right']}/{d['seeds']}",
                _join(rm, ".3f"),
                _join(bd, ".3f"),
                " / ".join(_ratio(a, b) for a, b in zip(rm, bd)),
            ]
        ],
    )


def identify_fig6(d: dict) -> list[str]:
    rows = []
    for key in sorted(d, key=float):
        j = [d[key][f"joint{i}"] for i in range(len(d[key]))]

        def col(name, j=j):
            return " / ".join(_num(_deg(x[name]), ".3f") for x in j)

        rows.append(
            [
                _mm_label(key),
                col("rmse"),
                col("bound"),
                " / ".join(_ratio(x["rmse"], x["bound"]) for x in j),
                col("closed_form"),
                col("offset_free"),
                col("crb"),
                " / ".join(_ratio(x["offset_free"], x["crb"]) for x in j),
            ]
        )
    return _table(
        ["noise", "RMSE refined", "bound", "ratio", "paper's closed form", "offset-free", "CRB", "ratio"], rows
    ) + [
        "Degrees, joint 1 / joint 2, over the seeds with the structure right (the benchmark prints how many;",
        "its JSON does not carry the count). ![Fig. 6](figures/fig6_joint_rmse.png)",
        "",
    ]


def identify_mechanisms(d: dict) -> list[str]:
    rows = []
    for scene, s in d.items():
        joints = s["joints"]
        types = [j["type"] for j in joints]

        def col(name, joints=joints):
            return " / ".join(_si(j[name], j["type"]) for j in joints)

        units = sorted({_unit(t) for t in types})
        rows.append(
            [
                scene,
                f"{s['all_right']}/{s['seeds']}",
                " / ".join(types),
                " / ".join(f"{_si(j['rmse'], j['type'])} {_unit(j['type'])}" for j in joints)
                if len(units) > 1
                else col("rmse") + f" {units[0]}",
                col("bound"),
                " / ".join(_ratio(j["rmse"], j["bound"]) for j in joints),
                col("offset_free"),
                col("crb"),
                " / ".join(_ratio(j["offset_free"], j["crb"]) for j in joints),
            ]
        )
    return _table(["scene", "all right", "joints", "RMSE", "bound", "ratio", "offset-free", "CRB", "ratio"], rows)


def identify_speed(d: dict) -> list[str]:
    return _table(
        ["identification", "peak memory", "pairwise statistics", "floor (all N^2 T distances)", "ratio", "found"],
        [
            [
                f"{d['identify_s']:.2f} s",
                f"{d['peak_mb']:.0f} MB",
                f"{d['pairs_s']:.2f} s",
                f"{d['floor_s']:.2f} s",
                f"{d['ratio_pairs_to_floor']:.2f}",
                f"{d['bodies']} bodies, {d['kind']} ({', '.join(d['joints'])})",
            ]
        ],
    )


# -- tracking (tools/bench_track.py) --------------------------------------------------------------


def _quality_row(r: dict) -> list[str]:
    cov = ", ".join(f"{k.replace('_', ' ')} {100 * v:.0f}%" for k, v in r["covered"].items())
    return [
        r["scene"],
        r["tracks"],
        f"{100 * r['purity']:.1f}%",
        f"{r['median_drift_mm']:.2f} mm / {r['moving_drift_mm']:.1f} mm",
        f"{r['median_length']:.0f}",
        cov,
        f"{100 * r['reid_fraction']:.0f}%",
    ]


QUALITY_HEADER = [
    "scene",
    "tracks",
    "purity",
    "median drift (all / on moving bodies)",
    "median length",
    "frames with >= 8 tracks, per moving body",
    "re-identified",
]


def track_quality(rows: list) -> list[str]:
    seeds = sorted({r["seed"] for r in rows})
    return _table(QUALITY_HEADER, [_quality_row(r) for r in rows]) + [f"(recording seed {seeds[0]})", ""]


def _joints_row(name: str, sel: list[dict]) -> list[str]:
    ok = [r for r in sel if r.get("structure_ok") and r.get("bodies_ok")]
    failed = [r["seed"] for r in sel if not (r.get("structure_ok") and r.get("bodies_ok"))]
    fail = ", ".join(
        f"{r['seed']} ({r.get('n_bodies', '-')}/{r.get('n_bodies_true', '-')} bodies"
        + (f"; {r['error']})" if "error" in r else ")")
        for r in sel
        if r["seed"] in failed
    )
    fail = fail or "none"
    if not ok:
        return [name, f"0/{len(sel)}", "-", "-", "-", "-", fail]
    types = ok[0]["joint_types"]
    n = len(types)
    per_seed = [[r["rmse"][j] for r in ok] for j in range(n)]
    rm = [_rms(v) for v in per_seed]
    med = [_median(v) for v in per_seed]
    worst = [max((x for x in v if x is not None and not math.isnan(x)), default=float("nan")) for v in per_seed]
    seen = [min(r["observed"][j] for r in ok) for j in range(n)]
    return [
        name,
        f"{len(ok)}/{len(sel)}",
        _units_line(rm, types),
        _units_line(med, types),
        _units_line(worst, types),
        " / ".join(f"{100 * v:.0f}%" for v in seen),
        fail,
    ]


JOINTS_HEADER = [
    "scene",
    "bodies and structure right",
    "joint RMSE over those seeds",
    "median seed",
    "worst seed",
    "frames with a value, fewest",
    "failed seeds (bodies found/true)",
]


def track_joints(rows: list) -> list[str]:
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    return _table(JOINTS_HEADER, [_joints_row(s, [r for r in rows if r["scene"] == s]) for s in scenes])


def track_d435(rows: list) -> list[str]:
    return (
        _table(QUALITY_HEADER, [_quality_row(rows[0])])
        + [f"(recording seed {rows[0]['seed']}, the D435 depth noise model)", ""]
        + _table(JOINTS_HEADER, [_joints_row("paper-2r, D435", rows)])
    )


def track_speed(d: dict) -> list[str]:
    return _table(
        ["ms per frame", "frames per second", "inside OpenCV (the floor)", "ratio", "live tracks"],
        [
            [
                f"{d['ms_per_frame']:.2f}",
                f"{d['fps']:.0f}",
                f"{d['floor_ms_per_frame']:.2f} ms",
                f"{d['ratio_to_floor']:.2f}",
                f"{d['live_tracks']:.0f}",
            ]
        ],
    )


# -- servo (tools/bench_servo.py) ---------------------------------------------------------------


def servo_fig7(d: dict) -> list[str]:
    rows = [
        [
            _mm_label(k),
            _signed(r["final_deg"]),
            _join(r["last2s_max_deg"]),
            _join(r["overshoot_deg"]),
            _settle(r["settle_1deg_s"]),
            _settle(r["settle_3deg_s"]),
        ]
        for k, r in sorted(d.items(), key=lambda kv: float(kv[0]))
    ]
    return _table(
        ["noise", "final error", "largest error, last 2 s", "overshoot", "settling to 1 deg", "to 3 deg"], rows
    ) + ["Degrees, joint 1 / joint 2. ![Fig. 7](figures/fig7_servo.png)", ""]


def _mapping(act, sign) -> str:
    return ", ".join(f"{a}:{'+' if s > 0 else '-' if s < 0 else '?'}" for a, s in zip(act, sign))


def _scores_cells(s: dict) -> list[str]:
    units = s["units"]
    final = " / ".join(f"{_num(v, '+.2f')} {u}" for v, u in zip(s["final"], units))
    if len(set(units)) == 1:
        final = _signed(s["final"]) + f" {units[0]}"
    return [final, _join(s["overshoot"]), _settle(s["settle_s"])]


def servo_mechanisms(d: dict) -> list[str]:
    rows = []
    for scene, s in d.items():
        rows.append(
            [
                scene,
                _mapping(s["mapping"], s["sign"]),
                "yes" if s["mapping_right"] else f"NO (truth {_mapping(s['truth'], s['truth_sign'])})",
                *_scores_cells(s),
                "yes" if s["converged"] else "no",
            ]
        )
    return _table(
        [
            "scene",
            "mapping (actuator:sign per joint)",
            "equals the simulator's",
            "final error",
            "overshoot",
            "settling (1 deg / 5 mm)",
            "converged",
        ],
        rows,
    )


def servo_wrong(d: dict) -> list[str]:
    rows = [
        [_mm_label(k), _join(r["rms_clean"], ".3f") + " deg", _join(r["rms_wrong"], ".3f"), _join(r["ratio"])]
        for k, r in sorted(d.items(), key=lambda kv: float(kv[0]))
    ]
    return _table(["noise", "no wrong matches", "with 20%", "ratio"], rows)


def servo_occlusion(d: dict) -> list[str]:
    rows = []
    for body, r in d.items():
        rows.append(
            [
                body,
                ", ".join(r["joints_missing"]) or "none",
                _join(r["missing_frames"], "d") + f" of {r['frames_hidden']}",
                _num(r["max_command_hidden"], ".3g"),
                _join(r["integrator_change_hidden"], ".3g") or "-",
                _signed(r["final"]) + " deg",
                _settle(r["settle_s"]),
            ]
        )
    return _table(
        [
            "hidden",
            "joints missing while hidden",
            "frames without a value while hidden (joint 1 / 2)",
            "largest command on them",
            "integrator change",
            "final error",
            "settling to 1 deg",
        ],
        rows,
    )


def servo_latency(d: dict) -> list[str]:
    rows = []
    for name, r in d.items():
        if isinstance(r, dict):
            calls = ", ".join(f"{k} {v:.1f}" for k, v in r["calls"].items())
            rows.append(
                [
                    f"{d['keypoints']} keypoints, {name}",
                    f"{r['ms_per_frame']:.2f}",
                    f"{r['floor_ms']:.2f}",
                    f"{r['ratio']:.1f}",
                    calls,
                ]
            )
    if "paper-2r_ms_per_frame" in d:
        rows.append(["paper-2r, 23 keypoints, 1 mm", f"{d['paper-2r_ms_per_frame']:.2f}", "", "", ""])
    return _table(
        [
            "input",
            "ms per frame",
            "floor (its numpy linear algebra, replayed)",
            "ratio",
            "linear-algebra calls per frame",
        ],
        rows,
    )


def _goal_cells(info: dict) -> list[str]:
    return [", ".join(str(v) for v in info["keypoints_found"]), _signed(info["goal_error"])]


def servo_image(d: dict) -> list[str]:
    out: list[str] = []
    p = d["paper-2r"]
    g = p["goal"]
    out += [
        f"paper-2r from image tracks: {p['bodies']} bodies; the goal image located in {g['find_s']:.2f} s with "
        f"{', '.join(str(v) for v in g['keypoints_found'])} keypoints per body, goal error "
        f"{_signed(g['goal_error'])} deg against the observer on the exact keypoints.",
        "",
        "Fig. 7 with the goal as that image (degrees, joint 1 / joint 2):",
        "",
    ]
    rows = []
    for k, s in sorted(p["keypoints"].items(), key=lambda kv: float(kv[0])):
        rows.append(
            [
                f"keypoints, {_mm_label(k)}",
                _signed(s["final"]),
                _join(s["last2s_max"]),
                _join(s["overshoot"]),
                _settle(s["settle_s"]),
            ]
        )
    it = p["image_tracking"]
    rows.append(
        [
            "image tracking",
            _signed(it["final"]),
            _join(it["last2s_max"]),
            _join(it["overshoot"]),
            _settle(it["settle_s"]),
        ]
    )
    out += _table(["eyes", "final error", "largest error, last 2 s", "overshoot", "settling to 1 deg"], rows)
    out += [
        f"Image tracking in the loop: joints observed in {100 * it['observed_fraction']:.0f}% of frames, mapping "
        f"{it['mapping']}. Per frame, one core, median: front end {it['front_ms_median']:.1f} ms (90th percentile "
        f"{it['front_ms_p90']:.1f}; CPU time {it['front_cpu_ms_median']:.1f}, 90th percentile "
        f"{it['front_cpu_ms_p90']:.1f}), observer {it['observer_ms_median']:.2f} ms.",
        "",
    ]
    if "image_occlusion" in p:
        out += ["A link hidden in the images (painted out from 1 to 2 s, PD, 10 s):", ""]
        rows = [
            [
                body,
                _join(r["missing_hidden"], "d") + " of 30",
                _join(r["missing_after"], "d"),
                _signed(r["final"]) + " deg",
                _settle(r["settle_s"]),
            ]
            for body, r in p["image_occlusion"].items()
        ]
        out += _table(
            [
                "hidden",
                "frames without a value while hidden (joint 1 / 2)",
                "frames without one after",
                "final error",
                "settling to 1 deg",
            ],
            rows,
        )
    if "other_cases" in p:
        out += ["Other recordings and starts (10 s each, the same goal image):", ""]
        rows = []
        for r in p["other_cases"]:
            head = [str(r["seed"]), _join(r["start_deg"], ".1f")]
            if "refused" in r:
                rows.append([*head, f"refused before any motion: {r['refused']}", "", "", "", ""])
            else:
                rows.append(
                    [
                        *head,
                        _signed(r["goal_error"]),
                        _signed(r["final"]),
                        _join(r["last2s_max"]),
                        _join(r["overshoot"]),
                        _settle(r["settle_s"]),
                    ]
                )
        out += _table(
            [
                "recording seed",
                "start (deg)",
                "goal error",
                "final error",
                "largest error, last 2 s",
                "overshoot",
                "settling to 1 deg",
            ],
            rows,
        )
    others = [k for k in d if k != "paper-2r"]
    if others:
        out += ["Other mechanisms from images (servoed 15 s on the true keypoints, 1 mm, the benchmark's `GAINS`):", ""]
        rows = []
        for name in others:
            r = d[name]
            head = [name, f"{r['bodies']} ({r['structure']})"]
            if "refused" in r:
                rows.append([*head, f"goal refused: {r['refused']}", "", "", "", ""])
            else:
                rows.append([*head, *_goal_cells(r["goal"]), *_scores_cells(r)])
        out += _table(
            [
                "scene",
                "bodies",
                "keypoints found per body",
                "goal error",
                "final error",
                "overshoot",
                "settling (1 deg / 5 mm)",
            ],
            rows,
        )
    return out


def servo_outside(d: dict) -> list[str]:
    if "error" in d:
        return [f"Random mechanism {d['seed']}: {d['error']}; not servoed.", ""]
    final = " / ".join(f"{_num(v, '+.2f')} {u}" for v, u in zip(d["final"], d["units"]))
    return _table(
        ["mechanism", "final error", "largest error in the last 2 s", "settling to 1 deg / 5 mm", "safety stop"],
        [
            [
                f"random {d['seed']} ({d['bodies']} bodies, {d['structure']})",
                final,
                _join(d["last2s_max"]),
                _settle(d["settle_s"]),
                d.get("stop") or "none",
            ]
        ],
    )


def observe_scenes(rows: list) -> list[str]:
    out = []
    for r in rows:
        out.append(
            f"**{r['scene']}** ({r['bodies']} bodies, {r['structure']}; a new recording of {r['frames']} frames; "
            f"the tracks' noise {r['tracks_sigma_mm']:.2f} mm):"
        )
        out.append("")
        cells = []
        for j in r["joints"]:
            if "rmse" not in j:
                cells.append([j["name"], "no simulator joint", "", "", "", ""])
                continue
            u = j["unit"]
            cells.append(
                [
                    f"{j['name']} ({j['type']})",
                    f"{j['rmse']:.3f} {u}",
                    f"{j['offset_free']:.3f} {u}",
                    f"{j['bound']:.3f} {u}",
                    f"{j['ratio']:.2f} ({j['ratio_offset_free']:.2f})",
                    f"{100 * j['coverage']:.1f}%",
                ]
            )
        out += _table(["joint", "RMSE", "offset-free", "bound", "ratio (offset-free)", "coverage"], cells)
        lat = r["latency_ms"]
        out.append("")
        out.append(
            f"Latency per frame, one core: median {lat['median']:.2f} ms (floor {lat['floor_median']:.2f} ms, ratio "
            f"{lat['ratio_median_to_floor']:.2f}), 99th percentile {lat['p99']:.2f} ms, largest {lat['max']:.1f} ms, "
            f"first frame {lat['first_frame']:.0f} ms."
        )
        out.append("")
    return out


def general_summary(d: dict) -> list[str]:
    rows = []
    for name, a in d.items():
        if not a.get("cases"):
            rows.append([name.replace("_", " "), "0", "", "", "", "", "", "", "", ""])
            continue
        rows.append(
            [
                name.replace("links_ge_", "every link >= ").replace("px", " px").replace("_", " "),
                str(a["cases"]),
                str(a["excitation_ok"]),
                f"{a['right']} ({100 * a['right_fraction']:.0f}%)",
                str(a.get("silently_wrong", "-")),
                str(a["errors"]),
                _num(a.get("median_tracks_per_moving_body"), ".1f"),
                _pct(a.get("median_purity")),
                _num(a.get("median_moving_drift_mm")),
                _num(a.get("median_rmse_over_bound")),
            ]
        )
    header = [
        "mechanisms",
        "cases",
        "excitation enough",
        "bodies, types, structure right",
        "wrong, given as a whole chain or tree",
        "stage errors",
        "tracks per moving body a frame (median)",
        "purity",
        "moving drift mm",
        "RMSE / bound (right joints, median)",
    ]
    return _table(header, rows)


def general_cases(rows: list) -> list[str]:
    cells = []
    for r in rows:
        per_body = r.get("tracks_per_moving_body", {})
        moved = r.get("swing_over_wanted") or [float("nan")]
        ratio = [a / b for a, b in zip(r.get("rmse", []), r.get("bound", [])) if b]
        ok = r.get("bodies_ok") and r.get("structure_ok")
        verdict = "right" if ok else ("error: " + r["error"] if "error" in r else "wrong")
        if not ok and r.get("complete"):
            verdict = "WRONG, given as whole"
        # the finding against the structure first, else the last note
        notes = (r.get("incomplete") or []) + (r.get("notes") or [])[-1:]
        cells.append(
            [
                str(r["seed"]),
                f"{r['kind']} {''.join(t[0].upper() for t in r['joint_types'])}",
                f"{r['size'][0]}x{r['size'][1]}",
                f"{r['min_link_px']:.0f}",
                ", ".join(r.get("textures", [])),
                f"{min(moved):.2f}",
                _num(min(per_body.values()) if per_body else None, ".1f"),
                _pct(r.get("purity")),
                f"{r.get('n_bodies', '-')}/{r.get('n_bodies_true', '-')}",
                _num(max(ratio) if ratio else None),
                verdict if ok or not notes else f"{verdict}: {notes[0]}",
            ]
        )
    header = [
        "seed",
        "mechanism",
        "size",
        "thinnest link px",
        "textures",
        "moved / wanted",
        "tracks per moving body (least)",
        "purity",
        "bodies",
        "RMSE / bound (worst)",
        "result",
    ]
    return _table(header, cells)


def _robust_rows(groups: dict, label) -> list[list[str]]:
    rows = []
    for key, g in groups.items():
        if not isinstance(g, dict) or "n" not in g:
            continue
        rows.append(
            [label(key), f"{g['right']} of {g['n']}", str(g["undecided"]), str(g["wrong"]), _num(g.get("worst_ratio"))]
        )
    return rows


def robust_summary(d: dict) -> list[str]:
    out = ["Wrong observations (uniform random points in place of a fraction of the observations):", ""]
    out += _table(
        ["fraction wrong", "right", "cannot decide", "wrong", "worst RMSE / clean bound"],
        _robust_rows(d["outliers"], lambda k: f"{100 * float(k):.0f}%"),
    )
    noise = d["noise"]
    out += ["", "Noise misstated (`--noise-mm` a multiple of the true noise; none: estimated from the data):", ""]
    out += _table(
        ["noise given", "right", "cannot decide", "wrong", "worst RMSE / bound"],
        _robust_rows(noise, lambda k: "none" if k == "None" else f"{float(k):g} x true"),
    )
    same = noise.get("types_same")
    if same:
        out += ["", f"The type decisions are the same at every noise given on {same['same']} of {same['of']} scenes."]
    return out + [""]


def robust_cases(rows: list) -> list[str]:
    bad = [r for r in rows if not r.get("right")]
    if not bad:
        return ["Every case right.", ""]
    cells = [
        [
            r["section"],
            r["scene"],
            f"{100 * r['fraction']:.0f}%" if r["section"] == "outliers" else f"{r['factor']} x",
            "wrong" if r.get("wrong") else "cannot decide",
            r.get("undecided") or "",
        ]
        for r in bad
    ]
    return _table(["section", "scene", "setting", "result", "what it said"], cells)


# -- the document -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Section:
    key: str  # in the JSON
    only: str  # the script's --only name ("": the script has none)
    title: str
    render: Callable


@dataclass(frozen=True)
class Bench:
    name: str  # runs/bench/<name>.json
    title: str
    script: str
    sections: tuple[Section, ...]


BENCHES = (
    Bench(
        "identify",
        "Identification",
        "tools/bench_identify.py",
        (
            Section("paper", "paper", "The paper's experiment", identify_paper),
            Section("d435", "d435", "Through a D435's depth", identify_d435),
            Section("fig6", "fig6", "Fig. 6: joint RMSE against noise", identify_fig6),
            Section("mechanisms", "mechanisms", "Other mechanisms", identify_mechanisms),
            Section("speed", "speed", "Speed", identify_speed),
        ),
    ),
    Bench(
        "track",
        "Tracking",
        "tools/bench_track.py",
        (
            Section("quality", "quality", "Track quality", track_quality),
            Section("joints", "joints", "From pixels to joints", track_joints),
            Section("d435", "d435", "Through a D435's depth", track_d435),
            Section("speed", "speed", "Speed", track_speed),
        ),
    ),
    Bench(
        "servo",
        "Servoing",
        "tools/bench_servo.py",
        (
            Section("servo", "fig7", "Fig. 7: servoing under keypoint noise", servo_fig7),
            Section("mechanisms", "mechanisms", "Every mechanism", servo_mechanisms),
            Section("wrong_matches", "wrong", "Wrong matches", servo_wrong),
            Section("occlusion", "occlusion", "Occlusion", servo_occlusion),
            Section("latency", "latency", "Observer latency", servo_latency),
            Section("image", "image", "From images: the goal as an image, image tracking in the loop", servo_image),
            Section("outside", "outside", "A mechanism from outside data/: image eyes, an image goal", servo_outside),
        ),
    ),
    Bench(
        "general",
        "Generality: random mechanisms from pixels",
        "tools/bench_general.py",
        (
            Section("summary", "", "Summary", general_summary),
            Section("cases", "", "Every mechanism", general_cases),
        ),
    ),
    Bench(
        "robust",
        "Robust identification: wrong observations, misstated noise",
        "tools/bench_robust.py",
        (
            Section("summary", "", "Summary", robust_summary),
            Section("cases", "", "The cases not right", robust_cases),
        ),
    ),
    Bench(
        "observe",
        "Virtual encoders (obik-observe)",
        "tools/bench_observe.py",
        (Section("scenes", "scenes", "A model from pixels, observed on a new recording", observe_scenes),),
    ),
)


@dataclass(frozen=True)
class Source:
    path: pathlib.Path
    data: dict
    meta: dict | None
    when: datetime.datetime


def _load(folder: pathlib.Path, bench: Bench, problems: list[str]) -> list[Source]:
    out = []
    for path in [folder / f"{bench.name}.json", *sorted(folder.glob(f"{bench.name}-*.json"))]:
        if not path.is_file():
            continue
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            problems.append(f"{path}: unreadable ({exc})")
            continue
        meta = data.get("meta") if isinstance(data.get("meta"), dict) else None
        when = datetime.datetime.fromtimestamp(path.stat().st_mtime, datetime.UTC)
        if meta and meta.get("date"):
            try:
                when = datetime.datetime.fromisoformat(meta["date"])
            except ValueError:
                pass
        out.append(Source(path, data, meta, when))
    return out


def _short(path: pathlib.Path) -> str:
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def _command(bench: Bench, src: Source) -> str:
    """The command recorded in the JSON, else the one that writes that file."""
    if src.meta and src.meta.get("command"):
        return src.meta["command"]
    only = "" if src.path.stem == bench.name else f" --only {src.path.stem.removeprefix(bench.name + '-')}"
    return f"{PY} {bench.script}{only}"


def _provenance(src: Source) -> str:
    m = src.meta
    if not m or not m.get("commit"):
        return f"commit and date not recorded in the JSON, file written {src.when:%Y-%m-%d %H:%M} UTC"
    dirty = ", with uncommitted changes" if m.get("dirty") else ""
    took = f", took {m['seconds']:.0f} s" if m.get("seconds") is not None else ""
    return f"commit {m['commit'][:10]}{dirty}, {src.when:%Y-%m-%d %H:%M} UTC{took}"


def read_notes(path: pathlib.Path) -> dict[str, str]:
    """``## key`` headings of the notes file and the text under each (the text before the first
    heading is for its editors)."""
    notes: dict[str, str] = {}
    if not path.is_file():
        return notes
    key = None
    for line in path.read_text().splitlines():
        m = re.match(r"^## (.+?)\s*$", line)
        if m:
            key = m.group(1)
            notes[key] = ""
        elif key is not None:
            notes[key] += line + "\n"
    return {k: v.strip() for k, v in notes.items()}


def build(folder: pathlib.Path, notes_path: pathlib.Path, remark: str = "") -> tuple[str, list[str]]:
    """The document's text and the problems found (missing files, sections, layouts);
    ``remark``, a line on this version for the header (how the runs were made)."""
    notes = read_notes(notes_path)
    problems: list[str] = []
    body: list[str] = []
    used: dict[pathlib.Path, tuple[Source, list[str], str]] = {}
    for bench in BENCHES:
        sources = _load(folder, bench, problems)
        body += [f"## {bench.title}: `{PY} {bench.script}`", ""]
        if not sources:
            problems.append(f"{_short(folder / (bench.name + '.json'))}: missing (run {PY} {bench.script})")
        if notes.get(bench.name):
            body += [notes[bench.name], ""]
        known = {s.key for s in bench.sections} | {"meta"}
        for src in sources:
            for extra in sorted(set(src.data) - known):
                problems.append(f"{_short(src.path)}: section {extra!r} is not one this script renders")
        for sec in bench.sections:
            body += [f"### {sec.title}", ""]
            have = [s for s in sources if sec.key in s.data]
            if not have:
                run = f"{PY} {bench.script}" + (f" --only {sec.only}" if sec.only else "")
                problems.append(f"{bench.name} section {sec.key!r}: not in {_short(folder)} (run {run})")
                body += [
                    f"*Not measured in this version: no {bench.name} JSON in runs/bench has it (`{run}` writes it).*",
                    "",
                ]
            else:
                src = max(have, key=lambda s: s.when)
                used.setdefault(src.path, (src, [], _command(bench, src)))[1].append(sec.key)
                body += [f"Produced by `{_command(bench, src)}`: {_provenance(src)}.", ""]
                try:
                    body += sec.render(src.data[sec.key])
                except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
                    msg = f"{_short(src.path)} section {sec.key!r}: layout not recognised ({type(exc).__name__}: {exc})"
                    problems.append(msg)
                    body += [
                        f"*The JSON of this section has a layout this script does not know "
                        f"({type(exc).__name__}: {exc}): update tools/benchmarks_doc.py.*",
                        "",
                    ]
            note = notes.get(f"{bench.name}/{sec.key}")
            if note:
                body += [note, ""]
    known_notes = {b.name for b in BENCHES} | {f"{b.name}/{s.key}" for b in BENCHES for s in b.sections}
    for key, text in notes.items():
        if key not in known_notes:
            body += [f"## {key}", "", text, ""]

    head = [
        "# Benchmarks",
        "",
        "<!-- Written by tools/benchmarks_doc.py: edit docs/benchmark-notes.md or the script, not this file. -->",
        "",
        "Written by `tools/benchmarks_doc.py` from the benchmarks' JSON in `runs/bench/` and the notes in",
        "[benchmark-notes.md](benchmark-notes.md). Each section names the command that produced its figures and",
        "the run they came from. Measured on a shared 2-core machine: times vary with its load, so compare the",
        "ratios to a floor measured in the same run rather than the times themselves. How the methods work:",
        "[method.md](method.md).",
        "",
        f"This version came from the runs below. {remark}".rstrip(),
        "",
    ]
    used_rows = sorted(used.values(), key=lambda v: str(v[0].path))
    rows = [[f"`{_short(src.path)}`", ", ".join(secs), _provenance(src), f"`{cmd}`"] for src, secs, cmd in used_rows]
    head += _table(["file", "sections", "run", "command"], rows) if rows else ["no JSON found in runs/bench.", ""]
    if problems:
        head += ["Not in this version (or not rendered):", ""] + [f"- {p}" for p in problems] + [""]
    return "\n".join(head + body).rstrip() + "\n", problems


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--bench", default=str(ROOT / "runs" / "bench"), help="the benchmarks' JSON folder (runs/bench)")
    p.add_argument("--notes", default=str(ROOT / "docs" / "benchmark-notes.md"), help="the fixed notes")
    p.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"), help="the document to write")
    p.add_argument("--remark", default="", help="a sentence for the header on how these runs were made")
    args = p.parse_args()
    text, problems = build(pathlib.Path(args.bench), pathlib.Path(args.notes), args.remark)
    for msg in problems:
        print(f"benchmarks_doc: {msg}", file=sys.stderr)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
