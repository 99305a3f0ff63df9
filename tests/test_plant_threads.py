"""Threaded steps of the accurate plant and the push's load columns (issue 8).

- The column split is a fixed function of (k, threads); with a backend whose solve releases
  the GIL (SuperLU) two threads give the one-thread states to rounding, on a 3-D FEM beam
  large enough for the threads to be used; with CHOLMOD (scikit-sparse or cvxopt: GIL held)
  a step never splits.
- The pool lives with the plant: created once, stopped by close(), ``with`` and garbage
  collection; a worker's error reaches the caller only after every slice has finished.
- A run whose pushes share one direction needs one load column: the same closed loop as with
  the three columns of the marker, to rounding (the two plants solve and sum with different
  column counts).
"""

from __future__ import annotations

import gc
import itertools
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from softtrack_cli.errors import InputError
from softtrack_cli.linsolve import installed_backends
from softtrack_cli.model import plant as plant_module
from softtrack_cli.model.loads import force_coordinates, force_directions, region_load
from softtrack_cli.simulate.closed_loop import ActuatorLimits
from softtrack_cli.simulate.loop_plants import FullOrderPlant, ImpulseResponsePlant
from softtrack_cli.model.plant import THREAD_MIN_WORK, AccuratePlant, column_blocks
from softtrack_cli.simulate.scenarios import push_on_target, run_baseline, run_scenario, static_gain
from test_closed_loop import H, PUSH_RADIUS, beam, build_loop

#: Threaded against one-thread states, relative to the largest |x|. A 4-column SuperLU solve
#: and two 2-column ones of the same right-hand sides differ by ~1e-16 relative per column
#: (BLAS trsm/gemm blocking); through T·substeps = 100 solves of the damped period map of a
#: stiff beam that stays below ~1e-11 (measured 4e-12 on a 4500-DOF beam, 0 on this one). A
#: column given to the wrong slice, or a slice advanced twice, is an O(1) error.
THREADS_RTOL = 1e-10

POOL_PREFIX = "softtrack-plant"


#: One load column against three, relative to the largest |value| of the run. The two plants
#: add the same nonzero terms (the dropped load columns carry exact zeros), but not with the
#: same widths: ``Z = M⁻¹[Hᵀ L_f]`` is solved with m + 1 or m + 3 right-hand sides, which a
#: multi-column solve may round differently per column (BLAS blocking), and the impulse
#: responses are sampled with 5 or 7 columns. Each period therefore differs by a few ulps
#: (ε = 1.1e-16) of its terms (κ(M) ≈ 17 on this beam: the solves lose nothing that counts),
#: and the stable loop carries that forward through its gains (L_i amplifies it most in u).
#: Measured over the 117 periods: up to 1.1e-12 (u, cholespy), 3.6e-13 to 7.5e-13 (SuperLU),
#: 0 stepped with CHOLMOD's supernodal solves, up to 1e-12 by impulse responses. A push given
#: to the wrong column, or scaled twice by the basis, is an O(1) difference.
SAME_RUN_RTOL = 1e-10


def assert_same_run(actual: np.ndarray, desired: np.ndarray, name: str) -> None:
    scale = np.abs(desired).max()
    assert scale > 0, name
    np.testing.assert_allclose(actual, desired, rtol=0, atol=SAME_RUN_RTOL * scale, err_msg=name)



def pool_threads() -> set[int]:
    return {t.ident for t in threading.enumerate() if t.name.startswith(POOL_PREFIX)}


@pytest.fixture(scope="module")
def fem_beam():
    """A 20 × 2 × 2-cell beam, n = 540 DOFs: 4 columns make n·k above THREAD_MIN_WORK."""
    _, mech = beam(cells=(20, 2, 2))
    assert mech.n * 4 >= THREAD_MIN_WORK > mech.n
    return mech


def make_plant(mech, threads, backend="splu", substeps=10):
    return AccuratePlant(mech.M, mech.D, mech.K, mech.H, H, substeps=substeps, backend=backend,
                         rayleigh=(mech.rayleigh_mass, mech.rayleigh_stiffness), threads=threads)


def test_column_blocks_is_a_fixed_contiguous_split():
    assert column_blocks(7, 2) == [slice(0, 4), slice(4, 7)]
    assert column_blocks(5, 2) == [slice(0, 3), slice(3, 5)]
    assert column_blocks(1, 2) == [slice(0, 1)]
    assert column_blocks(3, 8) == [slice(0, 1), slice(1, 2), slice(2, 3)]
    for k in range(1, 20):
        for parts in range(1, 5):
            blocks = column_blocks(k, parts)
            widths = [b.stop - b.start for b in blocks]
            assert blocks[0].start == 0 and blocks[-1].stop == k
            assert all(a.stop == b.start for a, b in itertools.pairwise(blocks))
            assert len(blocks) == min(parts, k) and max(widths) - min(widths) <= 1
            assert widths == sorted(widths, reverse=True)


def test_two_threads_give_the_one_thread_states(fem_beam):
    """SuperLU releases the GIL: two threads each step two of the four columns."""
    mech = fem_beam
    rng = np.random.default_rng(0)
    U = 0.1 * rng.standard_normal((10, mech.m, 4))
    one, two = make_plant(mech, 1), make_plant(mech, 2)
    assert one.column_split(4) == [slice(0, 4)]
    assert two.uses_threads and two.column_split(4) == [slice(0, 2), slice(2, 4)]
    assert two.column_split(1) == [slice(0, 1)]  # one column: nothing to share
    before = pool_threads()
    a = one.simulate(np.zeros(2 * mech.n), U)
    b = two.simulate(np.zeros(2 * mech.n), U)
    assert pool_threads() - before, "the threaded plant did not start its pool"
    scale = np.abs(a).max()
    assert scale > 0
    assert np.abs(b - a).max() <= THREADS_RTOL * scale
    # each column is its own trajectory: the threaded run of column j alone is column j
    c = make_plant(mech, 2).simulate(np.zeros(2 * mech.n), U[:, :, 2:3])
    assert np.abs(c[:, :, 0] - b[:, :, 2]).max() <= THREADS_RTOL * scale
    # the internal state too (ã), and the solve count follows the slices
    s1 = one.step(one.zero_state(4), U[0])
    s2 = two.step(two.zero_state(4), U[0])
    assert np.abs(s2.a_free - s1.a_free).max() <= THREADS_RTOL * np.abs(s1.a_free).max()
    assert two.n_solves == 2 * one.n_solves
    one.close()
    two.close()


@pytest.mark.parametrize("backend", [b for b in installed_backends()
                                     if b not in plant_module.GIL_FREE_SOLVE_BACKENDS])
def test_steps_stay_in_the_calling_thread_when_the_solve_holds_the_gil(fem_beam, backend):
    """CHOLMOD through scikit-sparse or cvxopt holds the GIL while it solves: threads would
    only add work."""
    plant = make_plant(fem_beam, 2, backend=backend)
    assert plant.threads == 2 and not plant.uses_threads
    assert plant.column_split(7) == [slice(0, 7)]
    before = pool_threads()
    plant.step(plant.zero_state(4), np.ones(fem_beam.m))
    assert pool_threads() == before


def test_pool_lives_with_the_plant_and_stops_with_it(fem_beam):
    mech = fem_beam
    U = np.ones((mech.m, 4))
    before = pool_threads()
    plant = make_plant(mech, 2, substeps=1)
    state = plant.step(plant.zero_state(4), U)
    pool = plant._pool
    plant.step(state, U)
    assert plant._pool is pool  # no pool per step
    assert len(pool_threads() - before) == 1  # threads − 1 workers
    plant.close()
    assert pool_threads() == before
    plant.close()  # idempotent
    plant.step(state, U)  # a later step starts a new pool
    assert len(pool_threads() - before) == 1
    del plant, state
    gc.collect()
    assert pool_threads() == before  # stopped when the plant is collected
    with make_plant(mech, 2, substeps=1) as p:
        p.step(p.zero_state(4), U)
        assert len(pool_threads() - before) == 1
    assert pool_threads() == before
    with pytest.raises(plant_module.ParameterError, match="threads"):
        make_plant(mech, 0)


def test_worker_error_reaches_the_caller_after_every_slice():
    finished = []

    def work(b: slice) -> None:
        if b.start == 1:
            raise FloatingPointError("slice 1")
        time.sleep(0.05)
        finished.append(b.start)

    with ThreadPoolExecutor(2) as pool, pytest.raises(FloatingPointError, match="slice 1"):
        plant_module._run_blocks(pool, work, [slice(0, 1), slice(1, 2), slice(2, 3)])
    assert sorted(finished) == [0, 2]


# ----------------------------------------------------------------------------------------
# The push's load columns
# ----------------------------------------------------------------------------------------
def test_force_directions():
    e = np.eye(3)
    np.testing.assert_array_equal(force_directions([[0.0, 0.015, 0.0]]), e[:, [1]])
    np.testing.assert_array_equal(force_directions([[1.0, 0, 0], [0, 0, -2.0], [3.0, 0, 1.0]]), e[:, [0, 2]])
    np.testing.assert_array_equal(force_directions([[1.0, 2, 3], [0, 1, 0], [0, 0, 1]]), e)
    assert force_directions([]).shape == (3, 0) == force_directions([[0.0, 0, 0]]).shape
    B = force_directions([[1.0, 1.0, 0.0], [-2.0, -2.0, 0.0]])
    assert B.shape == (3, 1)
    np.testing.assert_allclose(np.abs(B[:, 0]), [2**-0.5, 2**-0.5, 0.0], rtol=0, atol=1e-15)
    forces = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [1.0, 2.0, 1.0]])
    B = force_directions(forces)
    assert B.shape == (3, 2)
    np.testing.assert_allclose(B.T @ B, np.eye(2), atol=1e-15)
    for F in forces:  # every force is B c with c = Bᵀ F
        np.testing.assert_allclose(B @ force_coordinates(B, F, "test"), F, atol=1e-15)
    with pytest.raises(InputError, match=r"push.*not in the plant's force directions"):
        force_coordinates(B, [1.0, 0.0, 0.0], "push")
    with pytest.raises(InputError, match="without a load matrix"):
        force_coordinates(np.zeros((3, 0)), [0.0, 1.0, 0.0], "push")
    np.testing.assert_array_equal(force_coordinates(np.zeros((3, 0)), np.zeros(3), "push"), [])


@pytest.fixture(scope="module")
def loop():
    return build_loop()


def test_one_load_column_is_the_three_column_push(loop):
    """A push along y through L_f e_y alone: the closed loop and the baseline of the
    three-column plant, to rounding, stepped and by impulse responses."""
    mesh, mech, red, design = loop
    load = region_load(mesh.nodes, mech.free_dofs, mesh.markers[0].point, PUSH_RADIUS)
    limits = ActuatorLimits.from_mechanical(mech)
    sc = push_on_target(mech.tracked_names, [0, 5e-4, 0], [0, 0.05, 0], H, settle=2.0,
                        duration=0.5, after=2.0)
    basis = force_directions([sc.push.force])
    three = FullOrderPlant.accurate(mech, H, load=load, W=red.W)
    one = FullOrderPlant.accurate(mech, H, load=load, force_basis=basis, W=red.W)
    assert (three.n_force, one.n_force) == (3, 1)
    # exact by construction: the one-column plant's input matrix is the three-column one's
    # with the x and z load rows dropped (L_f e_y picks a column)
    B3, B1 = three.stepper._H.toarray(), one.stepper._H.toarray()
    np.testing.assert_array_equal(B1, B3[[*range(mech.m), mech.m + 1]] * np.r_[np.ones(mech.m), basis[1]][:, None])
    a, b = run_scenario(sc, design, three, limits), run_scenario(sc, design, one, limits)
    assert a.saturation.any() and np.abs(a.force).max() > 0
    for name in ("y_t", "y_m", "u", "x_r"):
        assert_same_run(getattr(b, name), getattr(a, name), name)
    np.testing.assert_array_equal(b.force, a.force)  # the series itself, no arithmetic
    np.testing.assert_array_equal(b.saturation, a.saturation)
    G = static_gain(mech)
    assert_same_run(run_baseline(sc, one, limits, G).y_t, run_baseline(sc, three, limits, G).y_t, "baseline")
    fast3 = ImpulseResponsePlant.from_plant(three, tol=1e-10)
    fast1 = ImpulseResponsePlant.from_plant(one, tol=1e-10)
    assert fast1.markov.shape[2] == mech.m + 1 and fast3.markov.shape[2] == mech.m + 3
    np.testing.assert_array_equal(fast1.force_basis, basis)
    c, d = run_scenario(sc, design, fast3, limits), run_scenario(sc, design, fast1, limits)
    for name in ("y_t", "x_r"):
        assert_same_run(getattr(d, name), getattr(c, name), name)
    np.testing.assert_array_equal(d.saturation, c.saturation)
    # a push outside the plant's directions is refused, not dropped
    side = push_on_target(mech.tracked_names, [0, 5e-4, 0], [0.05, 0, 0], H, settle=0.2,
                          duration=0.2, after=0.2)
    for plant in (one, fast1):
        with pytest.raises(InputError, match="not in the plant's force directions"):
            run_scenario(side, design, plant, limits)
    with pytest.raises(InputError, match="orthonormal"):
        FullOrderPlant.accurate(mech, H, load=load, force_basis=np.array([[0.0], [2.0], [0.0]]))
