"""``pykin-grasp grasp``: one grasping motion from the command line, written and measured.

    pykin-grasp grasp --object mug --distance 1.5 --direction 30 --height 0.8 --out out/mug
    pykin-grasp grasp --object my_mug.ply --distance 1.2 --direction -20 --height 0.9 --out out/file --export glb,bvh,html,mp4

Writes ``OUT/motion.npz`` (``motion.Motion.save``; ``Motion.load`` reads it) and the chosen
exports (``--export npz,glb,bvh,html,mp4,png``: the body model's npz — AMASS keys for SMPL-X —,
glTF, BVH, the offline viewer, a video, a PNG strip), and prints the stage timings and the motion's own metrics: END-MJD (body / hand) against
its target pose, SKATING, V1/V5/V10 hand-object intersection and the fingertip distances to the
surface, measured by ``metrics.evaluate`` on the motion itself (its ``data`` row).
Directions and yaw are in degrees here (radians in the library).
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path
from typing import Any, Callable

HELP = "make one grasping motion of an object on a table: target pose, model, post-processing; write it and print its timings and metrics"


def save_motion(motion, out: Path, body_model, grasp_object) -> Path:
    """The motion itself (``Motion.save``; ``Motion.load`` reads it): ``out/motion.npz``."""
    return motion.save(out / "motion.npz")


def export_npz(motion, out: Path, body_model, grasp_object) -> Path:
    """The body model's own npz (``export.write_npz``): AMASS keys for SMPL-X
    (``out/motion_smplx.npz``), the documented Anny keys for Anny (``out/motion_anny.npz``)."""
    from pykin_grasp import export

    return export.write_npz(motion, out / f"motion_{motion.body.backend}.npz", body_model=body_model)


def export_glb(motion, out: Path, body_model, grasp_object) -> Path:
    """The skinned body, its animation, the object and the table as glTF: ``out/motion.glb``."""
    from pykin_grasp import export

    return export.write_glb(motion, out / "motion.glb", body_model=body_model, grasp_object=grasp_object)


def export_bvh(motion, out: Path, body_model, grasp_object) -> Path:
    """The skeleton and its motion as BVH: ``out/motion.bvh``."""
    from pykin_grasp import export

    return export.write_bvh(motion, out / "motion.bvh", body_model=body_model)


def export_html(motion, out: Path, body_model, grasp_object) -> Path:
    """The offline viewer: ``out/viewer/index.html``."""
    from pykin_grasp import viz

    return viz.write_viewer(motion, out / "viewer", body_model=body_model)


def export_mp4(motion, out: Path, body_model, grasp_object) -> Path:
    """A video rendered on the CPU: ``out/motion.mp4`` (``.gif`` where no encoder is found)."""
    from pykin_grasp import viz

    return viz.write_video(motion, out / "motion.mp4", body_model=body_model)


def export_png(motion, out: Path, body_model, grasp_object) -> Path:
    """A strip of the body at six instants: ``out/motion.png``."""
    from pykin_grasp import viz

    return viz.draw_strip(motion, out / "motion.png", body_model=body_model)


# Export format -> ``exporter(motion, out_dir, body_model, grasp_object) -> Path`` of the file
# written. The motion itself (``motion.npz``) is always written.
EXPORTERS: dict[str, Callable[[Any, Path, Any, Any], Path]] = {
    "npz": export_npz,
    "glb": export_glb,
    "bvh": export_bvh,
    "html": export_html,
    "mp4": export_mp4,
    "png": export_png,
}


def parse_exports(text: str) -> tuple[str, ...]:
    """The formats of a comma list ("npz,glb"), each a key of EXPORTERS.

    Raises:
        ValueError: an unknown format, naming the known ones.
    """
    parts = [part.strip() for part in text.split(",")] if text.strip() else []
    if any(not part for part in parts):
        raise ValueError(f"--export {text!r} has an empty entry: expected a comma list of {sorted(EXPORTERS)}, e.g. npz,glb")
    formats = tuple(dict.fromkeys(parts))
    unknown = [f for f in formats if f not in EXPORTERS]
    if unknown:
        raise ValueError(f"unknown export format(s) {unknown}: expected a comma list of {sorted(EXPORTERS)}")
    return formats


def parse_steps(text: str) -> tuple[str, ...]:
    """Post-processing stages of a comma list ("p1,p2,clear,p3"; "none" for none)."""
    from pykin_grasp.pipeline.generate import _check_steps

    if text.strip().lower() == "none":
        return ()
    parts = [part.strip() for part in text.split(",")]
    if any(not part for part in parts):
        raise ValueError(f"--steps {text!r} has an empty entry: expected a comma list such as p1,p2,clear,p3, or none for no post-processing")
    return _check_steps(tuple(parts))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--object", required=True, help="a library object name (e.g. mug) or a mesh file path")
    parser.add_argument("--distance", type=float, default=None, help="object distance from the start, m (default: drawn from --seed)")
    parser.add_argument("--direction", type=float, default=None, help="degrees about +Z from the character's facing: 0 ahead, 90 its left (default: drawn)")
    parser.add_argument("--height", type=float, default=None, help="table-top height, m (default: drawn)")
    parser.add_argument("--yaw", type=float, default=None, help="the object's rotation on the table, degrees (default: drawn)")
    parser.add_argument("--furniture", default="table", choices=("table", "counter", "shelf"),
                        help="what the object stands on: a table on legs (default), a counter (closed block) or a shelf (a board)")
    parser.add_argument("--body", default="anny", help="body model: anny (default) or smplx")
    parser.add_argument("--length", type=int, default=None, help="frames (default: the length rule of distance and turn)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the drawn values and the target pose (default 0)")
    parser.add_argument("--steps", default="p1,p2,clear,p3", help="post-processing stages, comma list of p1,p2,clear,p3 or none (default p1,p2,clear,p3)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument("--export", default="", help=f"comma list of exports besides OUT/motion.npz, of {sorted(EXPORTERS)} (default none)")
    parser.add_argument("--progress", action="store_true", help="a progress bar over the stages")


def measure(motion, body_model, grasp_object):
    """The metrics of one motion (``metrics.harness.SequenceResult``), the harness's own way:
    ``metrics.evaluate`` of the motion as its own ``data`` sequence."""
    from pykin_grasp import metrics

    report = metrics.evaluate([motion], "data", body_model=body_model, object_for=lambda ref: grasp_object, progress=False)
    return report.per_sequence["data"][0]


def format_report(motion, result) -> str:
    """The stage timings and metrics, as printed."""
    lines = [f"{motion.length} frames ({motion.duration:.2f} s at {motion.fps:g} fps), length {motion.info['length']['rule']}"]
    if not motion.info.get("reached", True):
        lines.append("the target pose is a best effort (report.reached False)")
    lines.append("stage timings (s): " + ", ".join(f"{stage} {seconds:.3f}" for stage, seconds in motion.timings.items()))
    volumes = "n/a" if result.v1_cm3 is None else f"{result.v1_cm3:.2f} / {result.v5_cm3:.2f} / {result.v10_cm3:.2f}"
    lines.append(f"END-MJD body {result.end_mjd_body_mm:.2f} mm, hand {result.end_mjd_hand_mm:.2f} mm")
    lines.append(f"SKATING {result.skating_cm_s:.2f} cm/s")
    lines.append(
        f"gait: no planted foot in {result.no_planted_share:.1%} of frames, foot acc. p99.5 {result.foot_acc_p995_m_s2:.1f} m/s^2, "
        f"pops (> 60 m/s^2) {result.pop_share:.2%}, cadence {result.cadence_steps_min:.0f} steps/min, stride {result.stride_m:.2f} m"
    )
    lines.append(f"V1 / V5 / V10 {volumes} cm^3")
    if result.fingertip_distance_mm is not None:
        tips = ", ".join(f"{d:.1f}" for d in result.fingertip_distance_mm)
        lines.append(f"fingertip distance to the surface (mm, thumb..pinky): {tips}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from pykin_grasp import objects
    from pykin_grasp.pipeline.generate import Placement, UnreachedGraspWarning, generate, load_body

    try:
        formats = parse_exports(args.export)
        steps = parse_steps(args.steps)
        if args.length is not None and args.length < 3:
            # (generate takes 2 frames; the command's measures, SKATING and the foot accelerations, need 3)
            raise ValueError(f"--length must be at least 3 frames for the grasp command (it measures accelerations), got {args.length}")
        if args.out.exists() and not args.out.is_dir():
            raise ValueError(f"--out {args.out} is a file; expected a folder to write the motion into (created if missing)")
        placement = Placement(
            distance=args.distance,
            direction=None if args.direction is None else math.radians(args.direction),
            height=args.height,
            yaw=None if args.yaw is None else math.radians(args.yaw),
            kind=args.furniture,
        )
        body_model = load_body(args.body)
        grasp_object = objects.load(args.object)  # once, for the motion and its metrics
        with warnings.catch_warnings():
            # format_report says so in its own words
            warnings.simplefilter("ignore", UnreachedGraspWarning)
            motion = generate(grasp_object, placement=placement, body=body_model, length=args.length, steps=steps, seed=args.seed, progress=args.progress)
        result = measure(motion, body_model, grasp_object)
        args.out.mkdir(parents=True, exist_ok=True)
        written = [save_motion(motion, args.out, body_model, grasp_object)]
        written += [EXPORTERS[name](motion, args.out, body_model, grasp_object) for name in formats]
    except (TypeError, ValueError, OSError) as error:  # OSError: missing SMPL-X files, an unwritable --out
        print(f"pykin-grasp grasp: {error}", file=sys.stderr)
        return 2
    print(format_report(motion, result))
    print("wrote " + ", ".join(str(path) for path in written))
    return 0
