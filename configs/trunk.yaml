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
    refinement: 1.0          # about the paper's 1557 nodes

material:
  young_modulus: 450.0e+3    # Pa, SoftRobots trunk
  poisson_ratio: 0.45
  density: 1070.0            # kg/m^3, silicone
  damping_ratio: 0.07        # 7 % at the first two distinct natural frequencies (bending 1 and 2)

assemble:
  h: 0.04                    # s, 25 Hz as in the paper
  scheme: exact
  mass: consistent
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

# the design, as the search chose it with no design keys (softtrack tune; README, "The design
# search"), checking every candidate on this trunk meshed twice as finely too (tune.refined_model;
# P1 elements converge from the stiff side, so the finer mesh is the more accurate robot): remove
# these two sections and `softtrack run` searches them again
observer:
  decay_rate: 0.1125
  disturbance_order: 0
  gain_bound: 10.0
controller:
  decay_rate: 0.425
  gain_bound: 300.0
  effort_penalty: 0.0
  condition_bound: 10000.0
