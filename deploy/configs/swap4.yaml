# Four drones on a 1.5 m circle swap to the antipodal points through the centre: the hardware acceptance
# scenario (tests/test_deploy_bridges.py flies it against fake Crazyflies, fake MAVLink vehicles and the sim).
name: swap4
description: 4 drones swap across a 1.5 m circle in an empty 10 x 10 x 3 m world
map: empty
time_limit_s: 30
drones:
  - {id: d1, start: [1.5, 0.0, 1.0], goal: [-1.5, 0.0, 1.0]}
  - {id: d2, start: [0.0, 1.5, 1.0], goal: [0.0, -1.5, 1.0]}
  - {id: d3, start: [-1.5, 0.0, 1.0], goal: [1.5, 0.0, 1.0]}
  - {id: d4, start: [0.0, -1.5, 1.0], goal: [0.0, 1.5, 1.0]}
