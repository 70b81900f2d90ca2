"""Mesh repair candidates on each kind of broken mesh, on the same inputs in the same run: does
the result pass as a solid (watertight, ``Mesh.solid_problem`` None, a valid manifold3d
Manifold), its volume error against the intended solid, its Hausdorff distance to the intended
solid and to the input (mm), and the median time.

    cd benchmarks && python mesh_repair.py [--repeats 3]

Candidates: ``trimesh`` (what objects.load did before: merge, fill_holes, fix_winding),
``pymeshfix`` (MeshFix, default repair, and keeping every component), ``winding`` (the
generalized-winding-number rebuild of the whole mesh, 64 cells), ``objects.repair`` (the chosen
route: fans + manifold3d union, the winding rebuild only for parts that cross themselves).
The broken meshes are the tests' (tests/broken_meshes.py).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import sys
import time

import numpy as np
import trimesh

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
import broken_meshes  # noqa: E402

from pykin_grasp import geometry  # noqa: E402
from pykin_grasp.objects import repair  # noqa: E402


def with_trimesh(mesh):
    mesh.merge_vertices()
    trimesh.repair.fill_holes(mesh)
    trimesh.repair.fix_winding(mesh)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def with_pymeshfix(keep_all):
    def run(mesh):
        import pymeshfix

        fix = pymeshfix.MeshFix(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32))
        fix.repair(joincomp=keep_all, remove_smallest_components=not keep_all)
        return trimesh.Trimesh(fix.points, fix.faces, process=True)

    return run


def with_winding(mesh):
    return repair._to_trimesh(repair.winding_remesh(mesh.vertices, mesh.faces))


def with_repair(mesh):
    return repair.repair_mesh(mesh, "bench").mesh


CANDIDATES = {"trimesh": with_trimesh}
if importlib.util.find_spec("pymeshfix") is not None:  # a peer only (pip install pymeshfix, or the bench extra)
    CANDIDATES.update({"pymeshfix": with_pymeshfix(False), "pymeshfix (all parts)": with_pymeshfix(True)})
else:
    print("pymeshfix not installed: its rows are left out (pip install pymeshfix)")
CANDIDATES.update({"winding (64)": with_winding, "objects.repair": with_repair})


def is_solid(mesh):
    if len(mesh.faces) == 0 or not mesh.is_watertight:
        return False
    core = geometry.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))
    return core.solid_problem is None and broken_meshes.to_manifold(mesh).status().name == "NoError"


def hausdorff(first, second, samples=20000):
    """Symmetric Hausdorff distance (m) by sampling both surfaces (nearest points: the compiled core)."""
    total = 0.0
    for a, b in ((first, second), (second, first)):
        points = np.concatenate([a.vertices, trimesh.sample.sample_surface(a, samples, seed=0)[0]])
        core = geometry.Mesh(np.asarray(b.vertices, dtype=np.float64), np.asarray(b.faces, dtype=np.int64))
        total = max(total, float(core.closest_points(points).distances.max()))
    return total


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    print(f"{'mesh':38s} {'candidate':22s} {'solid':>5s} {'volume':>9s} {'H intended':>10s} {'H input':>8s} {'ms':>7s}")
    for build in broken_meshes.KINDS:
        case = build()
        for name, run in CANDIDATES.items():
            times, result, error = [], None, None
            # the whole-mesh winding rebuild takes seconds: once is enough to rank it
            for _ in range(1 if name.startswith("winding") else args.repeats):
                start = time.perf_counter()
                try:
                    result = run(case.mesh.copy())
                except Exception as failure:  # noqa: BLE001 -- a candidate that fails is a row
                    error = failure
                    break
                times.append(time.perf_counter() - start)
            if error is not None or result is None or len(result.faces) == 0:
                print(f"{case.name:38s} {name:22s} {'fails':>5s}   ({type(error).__name__ if error else 'empty'})")
                continue
            solid = is_solid(result)
            volume = f"{result.volume / case.intended_volume - 1:+.1e}" if solid else "-"
            try:
                distances = f"{hausdorff(result, case.intended) * 1e3:10.3f} {hausdorff(result, case.mesh) * 1e3:8.3f}"
            except ValueError:  # degenerate faces in a candidate's output
                distances = f"{'-':>10s} {'-':>8s}"
            print(f"{case.name:38s} {name:22s} {'yes' if solid else 'no':>5s} {volume:>9s} {distances} {np.median(times) * 1e3:7.0f}")


if __name__ == "__main__":
    main()
