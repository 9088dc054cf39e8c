# Four drones in parallel lanes 1 m apart, neighbours flying in opposite directions (they pass each other at
# 1 m): the backend-comparison scenario -- little interaction, so sim and hardware fly the same paths and any
# difference is the vehicle's tracking and the bridge's timing, not a different avoidance manoeuvre.
name: lanes4
description: 4 drones in parallel 3 m lanes 1 m apart, alternating directions, in an empty world
map: empty
time_limit_s: 30
drones:
  - {id: d1, start: [-1.5, -1.5, 1.0], goal: [1.5, -1.5, 1.0]}
  - {id: d2, start: [1.5, -0.5, 1.0], goal: [-1.5, -0.5, 1.0]}
  - {id: d3, start: [-1.5, 0.5, 1.0], goal: [1.5, 0.5, 1.0]}
  - {id: d4, start: [1.5, 1.5, 1.0], goal: [-1.5, 1.5, 1.0]}
