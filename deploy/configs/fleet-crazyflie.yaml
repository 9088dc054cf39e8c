# A Crazyflie fleet: one Crazyradio channel/address per drone (cflib URIs). Merge rule: built-in defaults <
# `defaults` < `types[<type>]` < the drone's own entry (deploy/fleet.py). Lighthouse / mocap frame = swarm frame
# here, so no frame offsets.
defaults:
  command_rate_hz: 50          # full-state setpoints and the stateEstimate log block at 50 Hz
  on_plan_loss: hold           # hover where the last plan put it; land after hold_timeout_s without plans
  hold_timeout_s: 5.0
  connect_timeout_s: 10.0
types:
  cf21:
    setpoint: full_state       # int16 mm on the wire: |p|, |v|, |a| < 32.767
    takeoff_speed_mps: 0.4
    land_speed_mps: 0.3
drones:
  d1: {type: cf21, uri: "radio://0/80/2M/E7E7E7E701"}
  d2: {type: cf21, uri: "radio://0/80/2M/E7E7E7E702"}
  d3: {type: cf21, uri: "radio://0/90/2M/E7E7E7E703"}
  d4: {type: cf21, uri: "radio://0/90/2M/E7E7E7E704"}
