"""The main job, end to end on the default body model (Anny) and the default data (procedural).

    pykin-grasp demo --out demo_out

1. writes a small procedural grasp-motion dataset (objects on tables, target grasp poses found
   by optimisation on the compiled geometry, walk + reach motions with foot-contact labels);
2. evaluates motion methods on it and prints the paper's Table I (END-MJD, PSKL-J,
   INTER-VOLUME, SKATING, TIME): the data itself, the naive in-betweens (lerp + slerp, eased)
   that the motion model starts from, the shipped in-betweening model, and the model with the
   mean filter (p1), the foot clean-up (p2) and the hand refinement (p3);
3. generates grasping motions the way a user does (``pykin_grasp.generate``: target pose, model,
   p1-p3) for library objects and for a mesh file it writes first (a mug in two overlapping parts,
   the way meshes come from the web, which the loader repairs), and writes each one's motion and
   exports (npz, glTF, BVH), an offline HTML viewer of them all, a video and a PNG strip;
4. draws a PNG strip of a few of the dataset's motions.

Everything it needs ships with the package or is made here; nothing is downloaded.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path

HELP = "run the main job: a small procedural dataset and Table I over interp, the shipped model and p1-p3; grasps generated end to end, exported, in a viewer and a video"

# The rows of the demo's Table I.
DEMO_METHODS = ("data", "interp", "interp+smooth", "model", "model+p1", "model+p1+p2", "model+p1+p2+p3")

# Objects of the demo's dataset: two the procedural split holds out for test, two it trains on.
DEMO_OBJECTS = ("mug", "camera", "bottle", "binoculars")

# The grasps the demo generates through the pipeline: label, object (a library name, or None for
# the mesh file the demo writes), placement (distance m, direction rad, table height m, yaw rad).
DEMO_GRASPS = (
    ("mug", "mug", (1.2, 0.5, 0.8, 0.0)),
    ("bottle", "bottle", (1.0, -0.6, 0.75, 0.0)),
    ("mug_from_file", None, (1.3, 0.2, 0.85, 0.4)),
)


@dataclass
class DemoResult:
    """What the demo wrote. report: the ``metrics.EvaluationReport`` it printed; motions: label ->
    the generated ``motion.Motion``; exports: label -> {format: path}."""

    dataset_dir: Path
    report_json: Path
    report_markdown: Path
    picture: Path
    report: object
    mesh_file: Path | None = None
    motions: dict = field(default_factory=dict)
    exports: dict = field(default_factory=dict)
    viewer: Path | None = None
    video: Path | None = None
    strip: Path | None = None


def write_two_part_mug(path: Path) -> Path:
    """A mug as meshes often come: a cup and a handle as two separate closed parts that overlap
    (a cylinder, and a torus pushed into its wall), in one OBJ file, in metres."""
    import numpy as np
    import trimesh

    cup = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=48)
    cup.apply_translation([0.0, 0.0, 0.05])
    handle = trimesh.creation.torus(major_radius=0.028, minor_radius=0.008, major_sections=32, minor_sections=12)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([0.058, 0.0, 0.055])
    both = trimesh.util.concatenate([cup, handle])  # one soup, two shells crossing each other
    path.parent.mkdir(parents=True, exist_ok=True)
    both.export(path)
    return path


def run_demo(
    out: str | Path,
    n: int = 16,
    seed: int = 0,
    starts_per_target: int = 4,
    progress: bool = True,
    grasps=DEMO_GRASPS,
) -> DemoResult:
    """Run the demo into ``out`` (created). A second run with the same arguments reuses the
    dataset it finished (``build_dataset(..., resume=True)``).

    Args:
        out: output folder. n: sequences to generate (>= 1). seed: base seed (>= 0).
        starts_per_target: sequences sharing one target pose (different starting points).
        progress: show progress bars.
        grasps: the motions generated end to end (``DEMO_GRASPS``; empty for none).
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if starts_per_target < 1:
        raise ValueError(f"starts_per_target must be >= 1, got {starts_per_target}")
    from tqdm.auto import tqdm

    from pykin_grasp.data import GraspMotionDataset
    from pykin_grasp.data.procedural import ProceduralSettings, ProceduralSource, load_body_model
    from pykin_grasp.data.storage import build_dataset
    from pykin_grasp.metrics.harness import evaluate_dataset
    from pykin_grasp.viz import draw_sequences

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stages = tqdm(total=3, desc="demo", disable=not progress, leave=False)
    stages.set_postfix_str("dataset")
    dataset_dir = out / "dataset"
    settings = ProceduralSettings(objects=DEMO_OBJECTS, starts_per_target=starts_per_target)
    resume = (dataset_dir / "index.json").is_file()
    build_dataset(dataset_dir, ProceduralSource(settings), n=n, seed=seed, resume=resume, progress=progress)
    stages.update()

    # The demo set is small, so all of it is evaluated: the split rule would leave a handful of
    # sequences in test.
    stages.set_postfix_str("Table I")
    report = evaluate_dataset(dataset_dir, "all", DEMO_METHODS, progress=progress)
    report_json = out / "report.json"
    report_markdown = out / "report.md"
    report.write_json(report_json)
    report_markdown.write_text(report.to_markdown() + "\n")
    stages.update()

    dataset = GraspMotionDataset(dataset_dir, "all")
    # One sequence per target pose, so the strip shows different objects.
    shown = [dataset[i] for i in range(0, len(dataset), starts_per_target)][:4]
    body_model = load_body_model(settings)
    picture = draw_sequences(shown, body_model.parents, body_model.feet, out / "motions.png")
    result = DemoResult(dataset_dir, report_json, report_markdown, Path(picture), report)

    stages.set_postfix_str("grasps")
    if grasps:
        _generate_grasps(result, out, grasps, body_model, seed, progress)
    stages.update()
    stages.close()
    return result


def _generate_grasps(result: DemoResult, out: Path, grasps, body_model, seed: int, progress: bool) -> None:
    """The pipeline as a user calls it, then everything a user takes away from it."""
    from pykin_grasp.objects import MeshRepairWarning
    from pykin_grasp.pipeline import GraspRequest, Placement, generate_many

    requests = []
    for label, name, (distance, direction, height, yaw) in grasps:
        if name is None:
            result.mesh_file = write_two_part_mug(out / "inputs" / "two_part_mug.obj")
            name = str(result.mesh_file)
        requests.append(GraspRequest(name, Placement(distance, direction, height, yaw), seed=seed))
    motions = generate_many(requests, body=body_model, progress=progress)
    with warnings.catch_warnings():
        # The mesh file's repair was reported when generate loaded it; the writers below load
        # the object again from its ObjectRef and would repeat it.
        warnings.simplefilter("ignore", MeshRepairWarning)
        _write_grasps(result, out, grasps, motions, body_model)


def _write_grasps(result: DemoResult, out: Path, grasps, motions, body_model) -> None:
    from pykin_grasp import viz
    from pykin_grasp.pipeline.command import EXPORTERS, save_motion

    for (label, _, _), motion in zip(grasps, motions):
        # The files `pykin-grasp grasp --export npz,glb,bvh` writes, named as it names them.
        folder = out / "grasps" / label
        grasp_object = motion.object.load()
        written = {"motion": save_motion(motion, folder, body_model, grasp_object)}
        written.update({name: EXPORTERS[name](motion, folder, body_model, grasp_object) for name in ("npz", "glb", "bvh")})
        result.motions[label] = motion
        result.exports[label] = written
    result.viewer = viz.write_viewer(result.motions, out / "viewer", body_model=body_model, title="pykin-grasp demo")
    first = next(iter(result.motions.values()))
    result.video = viz.write_video(first, out / "grasp.mp4", body_model=body_model)
    result.strip = viz.draw_strip(first, out / "grasp.png", body_model=body_model)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (default demo_out)")
    parser.add_argument("--n", type=int, default=16, help="sequences to generate (default 16)")
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument("--starts-per-target", type=int, default=4, help="sequences sharing one target pose (default 4)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    try:
        result = run_demo(args.out, n=args.n, seed=args.seed, starts_per_target=args.starts_per_target, progress=not args.no_progress)
    except ValueError as error:
        print(f"pykin-grasp demo: {error}", file=sys.stderr)
        return 2
    print(result.report)
    for label, motion in result.motions.items():
        stages = ", ".join(f"{stage} {seconds:.2f}" for stage, seconds in motion.timings.items())
        reached = "" if motion.info.get("reached", True) else " (target pose a best effort)"
        print(f"{label}: {motion.length} frames{reached}; stage timings (s): {stages}")
    print(f"\nwrote {result.dataset_dir}/, {result.report_json}, {result.report_markdown}, {result.picture}")
    if result.motions:
        print(f"grasps: {result.viewer} (open it in a browser), {result.video}, {result.strip},")
        print("        " + ", ".join(f"{out.parent.name}/{out.name}" for written in result.exports.values() for out in written.values()))
    return 0
