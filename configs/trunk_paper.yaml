# The paper's design path on the trunk (docs/method.md §8; README, "Where softtrack departs
# from the paper"): backward-Euler design model at r = 8, η measured on that model.
# It certifies on the design model and is unstable on the accurate plant: certify exits 1.
# Same body, mesh and outputs as configs/trunk.yaml.
name: trunk_paper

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

reduce:
  order: 8
  design: backward-euler     # the paper's design model
  table_orders: [2, 4, 6, 8]

bound:
  plant: design              # η on the backward-Euler model, as the paper measured it

# the paper's (and its authors' toolbox's) decay rates: the design is given, not searched
observer:
  decay_rate: 0.15
controller:
  decay_rate: 0.05
