# Document section 4.1 (Fig. 13-15): driving up and down a university corridor without smoke.
# A 2 m wide, 26 m long corridor with door recesses, an open door into an office, a side
# corridor and some furniture; the robot drives to the far end, turns in place and comes back.
# World frame = odom, floor at z = 0; base_link is on the floor, the LiDAR 0.5 m above it, so
# the ceiling (2.8 m) lies at z = 2.3 m in the LiDAR frame: above room_height_max (2.0 m).
name: corridor
description: >
  No smoke. 2 m x 26 m corridor (ceiling 2.8 m) with five door recesses, an open office door,
  a side corridor and furniture; the robot drives up and down it at 0.5 m/s (Fig. 14, 15).
start_time_s: 1700000000
duration_s: 98.0

floor: {z: 0.0, reflectivity: 0.25}
ceiling: {z: 2.8, reflectivity: 0.7}
wall_defaults: {z_min: 0.0, z_max: 2.8, reflectivity: 0.55}

walls:
  # left wall (y = +1) with door recesses (1 m wide, 0.25 m deep) and a side corridor
  - polyline: [[0, 1], [4, 1], [4, 1.25], [5, 1.25], [5, 1], [10, 1], [10, 1.25], [11, 1.25],
               [11, 1], [16.5, 1], [16.5, 7], [18, 7], [18, 1], [22, 1], [22, 1.25],
               [23, 1.25], [23, 1], [26, 1]]
  # right wall (y = -1) with two recesses and the office door (x 12..13)
  - polyline: [[0, -1], [7, -1], [7, -1.25], [8, -1.25], [8, -1], [12, -1]]
  - polyline: [[13, -1], [19, -1], [19, -1.25], [20, -1.25], [20, -1], [26, -1]]
  # the office behind the door
  - polyline: [[10.5, -1], [10.5, -5], [15, -5], [15, -1]]
    reflectivity: 0.65
  # end walls (glass doors would be invisible: these are solid)
  - {from: [0, -1], to: [0, 1], reflectivity: 0.4}
  - {from: [26, -1], to: [26, 1], reflectivity: 0.4}

boxes:
  - {min: [8.3, 0.55, 0.0], max: [8.7, 0.95, 0.8], reflectivity: 0.3}      # waste bin
  - {min: [14.0, -0.97, 0.1], max: [16.0, -0.87, 0.7], reflectivity: 0.6}  # radiator
  - {min: [22.1, 1.0, 0.0], max: [22.9, 1.24, 1.8], reflectivity: 0.45}   # cabinet in a recess
  - {min: [13.0, -4.6, 0.0], max: [14.4, -3.8, 0.75], reflectivity: 0.35} # office desk
  - {min: [10.6, -2.6, 0.0], max: [11.0, -1.6, 1.9], reflectivity: 0.4}   # office shelf
  - {min: [2.5, -0.95, 0.4], max: [3.1, -0.75, 0.9], reflectivity: 0.8}   # notice board box

smoke: []

robot:
  waypoints: [[1.5, -0.15], [24.5, -0.15], [1.5, 0.15]]
  speed_mps: 0.5
  turn_rate_deg_s: 45
  start_delay_s: 1.0
  odom_rate_hz: 50

sensors:
  base_frame: base_link
  odom_frame: odom
  lidar:
    frame_id: velodyne
    xyz: [0.0, 0.0, 0.5]
    rate_hz: 10
    azimuth_step_deg: 0.2
  radar:
    frame_id: radar
    xyz: [0.0, 0.0, 0.3]        # below the LiDAR, same centre of rotation (Fig. 4)
    yaw_misalignment_deg: 0.3
    version_offset_deg: 0       # LUH
    rate_hz: 5
    phase_s: 0.04

windows:                      # 23 m legs at 0.5 m/s, a 180 deg turn at 45 deg/s
  outbound: [1.0, 47.0]
  turn: [47.0, 51.0]
  return: [51.0, 97.0]
