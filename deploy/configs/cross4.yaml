# Crossing traffic whose encounters the geometry decides (swap4's opposite: there, an exact 4-fold symmetry
# lets 1 cm or one replan period decide the side, deploy/README.md). Two head-on pairs through the middle,
# right-hand traffic: each drone flies 0.12 m to the right of its centre line, so flown straight the two drones
# of a pair would pass 0.24 m apart -- inside the planner's ellipsoid (semi-axis 0.27 m): they must deconflict,
# and the offsets fix the side. The east-west pair has 1.5 m to the middle, the north-south pair 3 m: the
# east-west pair meets and clears the middle first, the north-south drones cross its lanes 0.4 m behind it.
name: cross4
description: 4 drones in two head-on pairs crossing the middle, right-hand offsets and staggered arrivals
map: empty
time_limit_s: 30
drones:
  - {id: d1, start: [-1.5, -0.12, 1.0], goal: [1.5, -0.12, 1.0]}
  - {id: d2, start: [1.5, 0.12, 1.0], goal: [-1.5, 0.12, 1.0]}
  - {id: d3, start: [0.12, -3.0, 1.0], goal: [0.12, 1.5, 1.0]}
  - {id: d4, start: [-0.12, 3.0, 1.0], goal: [-0.12, -1.5, 1.0]}
