"""P1 against P2 on the trunk: size, assembly, factorisation and modal times, first frequency.

    python bench/bench_p2.py                      # refinements 0.5, 0.75, 1.0 (P2), 1, 2 (P1)
    python bench/bench_p2.py --p2 0.34 0.5 --p1 1 # others

Prints one row per model: vertices, nodes, free DOFs, nnz(K), the times of the mesh and of
the assembly of K and M (s), of one sparse Cholesky/LU factorisation of K, of the four lowest
modes (shift-invert Lanczos), and the first two frequencies. The whole-pipeline figures come
from ``/usr/bin/time -v softtrack run CONFIG`` (README).
"""

from __future__ import annotations

import argparse
import time

from softtrack_cli.threads import thread_limits


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--p1", type=float, nargs="*", default=[1.0, 2.0])
    parser.add_argument("--p2", type=float, nargs="*", default=[0.5, 0.75, 1.0])
    args = parser.parse_args()

    from softtrack_cli.fem.build import assemble_structure
    from softtrack_cli.fem.modal import natural_frequencies
    from softtrack_cli.mesh.trunk import TrunkParams, trunk_mesh
    from softtrack_cli.linsolve import factorize

    print(f"{'el.':4} {'ref.':>5} {'vertices':>9} {'nodes':>8} {'DOFs':>8} {'nnz(K)':>10} {'mesh s':>7} "
          f"{'asm s':>7} {'factor s':>8} {'modes s':>8} {'f1 Hz':>8} {'f2 Hz':>8}")
    for element, refinements in (("P1", args.p1), ("P2", args.p2)):
        for r in refinements:
            t0 = time.perf_counter()
            body = trunk_mesh(TrunkParams().refined(r))
            t1 = time.perf_counter()
            s = assemble_structure(body, young_modulus=450e3, poisson_ratio=0.45, density=1070.0, element=element)
            t2 = time.perf_counter()
            factorize(s.K, spd=True)
            t3 = time.perf_counter()
            f = natural_frequencies(s.K, s.M, 4).frequencies_hz
            t4 = time.perf_counter()
            print(f"{element:4} {r:5.2f} {len(body.nodes):9d} {s.n_nodes:8d} {s.K.shape[0]:8d} {s.K.nnz:10d} "
                  f"{t1 - t0:7.2f} {t2 - t1:7.2f} {t3 - t2:8.2f} {t4 - t3:8.2f} {f[0]:8.4f} {f[2]:8.4f}", flush=True)


if __name__ == "__main__":
    with thread_limits():
        main()
