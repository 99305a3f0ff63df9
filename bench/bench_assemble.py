"""Benchmark of stage ``assemble`` (method.md §2): times and peak memory of K, M, H, C.

Meshes the default trunk (``softtrack_cli.mesh.trunk``; a box of the same size if it is
missing) and a refined trunk of about ``--nodes`` nodes (default 100k, about 550k tets),
then assembles the structure (K, M, fixed DOFs eliminated) and the whole model (plus H,
C_m, C_t, D). Peak memory is measured by tracemalloc (numpy's allocations) in a second,
separate pass, because tracing slows the run.

    /work/venv/bin/python bench/bench_assemble.py [--nodes 100000] [--box] [--no-trace]

Target: the 100k-node mesh assembles K and M in under 30 s with a peak under 4 GB.
"""

from __future__ import annotations

import argparse
import gc
import resource
import time
import tracemalloc

from softtrack_cli.fem.build import assemble_structure, build_mechanical_model
from softtrack_cli.mesh.box import beam_body
from softtrack_cli.threads import thread_limits

MATERIAL = dict(young_modulus=450e3, poisson_ratio=0.45, density=1070.0)
MODEL = dict(
    rayleigh_mass=2.83, rayleigh_stiffness=1.17e-3, lumped_mass=False,
    measured=["tip", "cable1", "cable2", "cable3", "cable4"],
    tracked=["tip", "saddle = cable1 - cable2 + cable3 - cable4"],
    pretension=0.5, tension_min=0.0, tension_max=3.0,
)


def meshes(target_nodes: int, box: bool):
    """Yield (label, BodyMesh factory)."""
    if not box:
        try:
            from softtrack_cli.mesh.trunk import TrunkParams, trunk_mesh
        except ImportError:
            box = True
    if box:
        yield "box default", lambda: beam_body(0.18, 0.02, 0.02, cells=(40, 4, 4))
        k = max(2, round((target_nodes / 9.0) ** (1 / 3)))  # (9k+1)(k+1)^2 nodes
        yield f"box {9 * k}x{k}x{k}", lambda: beam_body(0.18, 0.02, 0.02, cells=(9 * k, k, k))
        return
    base = TrunkParams()
    factor = (target_nodes / base.n_nodes) ** (1 / 3)
    while base.refined(factor).n_nodes < target_nodes:
        factor *= 1.01
    yield "trunk default", lambda: trunk_mesh(base)
    yield f"trunk x{factor:.2f}", lambda: trunk_mesh(base.refined(factor))


def run(label: str, make, trace: bool) -> None:
    gc.collect()
    t0 = time.perf_counter()
    body = make()
    t1 = time.perf_counter()
    s = assemble_structure(body, **MATERIAL)
    t2 = time.perf_counter()
    model = build_mechanical_model(body, **MATERIAL, **MODEL)
    t3 = time.perf_counter()
    print(
        f"{label:16s} nodes {len(body.nodes):7d}  tets {len(body.tets):7d}  n {model.n:7d}  "
        f"nnz(K) {s.K.nnz:9d} | mesh {t1 - t0:6.2f} s  K+M {t2 - t1:6.2f} s  "
        f"model {t3 - t2:6.2f} s  | maxrss {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6:5.2f} GB"
    )
    del s, model
    if trace:
        gc.collect()
        tracemalloc.start()
        s = assemble_structure(body, **MATERIAL)
        _, peak_structure = tracemalloc.get_traced_memory()
        del s
        gc.collect()
        tracemalloc.reset_peak()
        model = build_mechanical_model(body, **MATERIAL, **MODEL)
        _, peak_model = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        del model
        print(f"{'':16s} traced peak: K+M {peak_structure / 1e9:5.2f} GB, whole model {peak_model / 1e9:5.2f} GB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=100_000, help="target node count of the large mesh")
    ap.add_argument("--box", action="store_true", help="box beams instead of the trunk")
    ap.add_argument("--no-trace", action="store_true", help="skip the tracemalloc pass")
    args = ap.parse_args()
    for label, make in meshes(args.nodes, args.box):
        run(label, make, trace=not args.no_trace)


if __name__ == "__main__":
    with thread_limits():  # BLAS and OpenMP on one thread, as the command line runs
        main()
