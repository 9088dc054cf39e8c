# A MAVLink fleet (ArduPilot copters in GUIDED; PX4 in OFFBOARD): one telemetry link per vehicle (pymavlink
# connection strings), MAVLink 2, common dialect. Each vehicle's LOCAL_NED origin (its EKF origin) sits at
# `frame_offset` in the swarm's ENU frame.
defaults:
  command_rate_hz: 30          # SET_POSITION_TARGET_LOCAL_NED rate
  setpoint: full_state         # position + velocity + acceleration (type_mask: yaw rate ignored)
  state_timeout_s: 1.0         # no LOCAL_POSITION_NED for 1 s: the vehicle is lost (reported, told to land)
types:
  sitl: {connect_timeout_s: 30.0}
drones:
  d1: {type: sitl, url: "udpin:0.0.0.0:14551", system_id: 1, frame_offset: [1.5, 0.0, 0.0]}
  d2: {type: sitl, url: "udpin:0.0.0.0:14552", system_id: 2, frame_offset: [0.0, 1.5, 0.0]}
  d3: {url: "/dev/serial/by-id/usb-telemetry-d3", system_id: 3, frame_offset: [-1.5, 0.0, 0.0]}
  d4: {url: "tcp:192.168.1.24:5760", system_id: 4, frame_offset: [0.0, -1.5, 0.0]}
