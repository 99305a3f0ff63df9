# The paper's trunk robot (Thieffry et al., Section VI-A; docs/method.md §1):
# 18 cm long, 2.5 cm diameter at the base, 1 cm at the tip, four cables at 90 degrees,
# base fixed, tip position measured. All values SI (m, s, N, kg, Pa).
name: trunk

mesh:
  source: trunk
  trunk:
    length: 0.18
    base_diameter: 0.025
    tip_diameter: 0.010
    n_cables: 4
    cable_radius_fraction: 0.75
    cable_end_fraction: 0.95
    # quadratic elements on a coarse mesh (147 vertices, 779 nodes): first bending mode within
    # 1.4 % of the converged one (`softtrack convergence configs/trunk.yaml`), where linear
    # elements on the paper's 1557-node mesh are 21 % too stiff (README, "The model")
    refinement: 0.49

material:
  young_modulus: 450.0e+3    # Pa, SoftRobots trunk
  poisson_ratio: 0.45
  density: 1070.0            # kg/m^3, silicone
  damping_ratio: 0.07        # 7 % at the first two distinct natural frequencies (bending 1 and 2)
  # no material box (material.uncertainty, method.md §4b): this design is stable at the four
  # vertices of E ±20 %, ζ ±50 % (spectral radius ≤ 0.963) but not certified there: η rises
  # to 0.52 at E −20 %, ζ −50 % and the manifold (41) to 23 × c; it is certified on
  # E ±5 %, ζ ±20 % (η 0.095, manifold 51 % of c). E ±20 % at the nominal damping stays
  # below as the other models soft and stiff (README, "The model")

assemble:
  h: 0.04                    # s, 25 Hz as in the paper
  scheme: exact
  mass: consistent
  element: P2                # 10-node tetrahedra (method.md §2b)
  cable_outputs: true        # motor encoders measure the cable displacements
  # four cables need at least four measured outputs (method.md §5)
  measured: [tip.x, tip.y, tip.z, cable1, cable2, cable3, cable4]
  # square tracking: the tip and the saddle pattern of the cables, reference 0 (method.md §6)
  tracked:
    - tip.x
    - tip.y
    - tip.z
    - {name: saddle, combination: {cable1: 1.0, cable2: -1.0, cable3: 1.0, cable4: -1.0}}
  actuation:
    pretension: 0.1          # N
    tension_min: 0.0         # N
    tension_max: 1.5         # N

reduce:
  # r = 16 holds both bending pairs (3.2 and 11.9 Hz) but not the 27 Hz pair, which the
  # bound's chirps up to Nyquist excite: η = 0.30 and the manifold 168 % of c; r = 18 holds
  # its first mode: η = 0.056, manifold under 20 % of c (README, "The model")
  order: 18

# the design, as the search chose it with no design keys (softtrack tune; README, "The design
# search"): the fastest push recovery among the loops certified for the robot, stable on
# every model of certify.other_models below, the bent trunk included (without it the search
# picks a fast observer, α_o 0.75, that the nonlinear trunk does not take), with spectral
# radius ≤ 0.97 on each (tune.radius_limit). Remove these two sections and `softtrack run`
# searches them again (about 2 min on two cores)
observer:
  decay_rate: 0.075          # α_o
  disturbance_order: 0       # q_d
  gain_bound: 10.0           # κ

controller:
  decay_rate: 0.525          # α_c
  gain_bound: 100.0          # κ_c
  effort_penalty: 0.0        # ρ_u
  condition_bound: 10000.0   # x̄

simulate:
  # the wanted trajectories the tip must follow (docs/config.md, simulate.trajectories)
  point_to_point: {targets: [[0.005, 0.0, 0.0], [0.0, 0.005, 0.0]], hold: 6.0}   # minimum-jerk moves, auto duration
  push: {target: [0.005, 0.0, 0.0], force: [0.0, 0.012, 0.0]}                    # about 10 mm at the tip
  sinusoid: {amplitude: 0.005, frequency: 0.5, duration: 10.0, axis: x}
  trajectories:
    - {name: figure8, kind: figure8, size: [0.005, 0.0025], period: 4.0, repetitions: 2}

certify:
  # the gains must hold on other models of the same robot, not only on the design model:
  # the same trunk meshed finer (31 000 DOFs, 0.12 % from the converged first frequency), a
  # silicone whose Young's modulus is 20 % off either way (between casts), and the trunk bent
  # by its cables, the tip 5 mm out: the tangent of the nonlinear (corotational) trunk there
  other_models:
    - {name: finer, overrides: {mesh: {trunk: {refinement: 1.0}}}}
    - {name: soft, overrides: {material: {young_modulus: 360.0e+3}}}    # E − 20 %
    - {name: stiff, overrides: {material: {young_modulus: 540.0e+3}}}   # E + 20 %
    - name: bent
      overrides: {assemble: {linearisation: equilibrium, linearisation_tensions: [0.22, 0.1, 0.1, 0.1]}}
