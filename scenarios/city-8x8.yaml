# A larger dense-urban district: 8 x 8 cells of 100 m, five strategic blocks, 6 UAVs.
name: city-8x8
area: {width_m: 800, height_m: 800}
grid: {rows: 8, cols: 8}
strategic:
  - {cell: [1, 1], demand: 3}
  - {cell: [2, 6], demand: 2}
  - {cell: [4, 3], demand: 4}
  - {cell: [6, 0], demand: 2}
  - {cell: [6, 6], demand: 3}
channel: {environment: dense-urban}
uav: {count: 6, max_count: 10, altitude_m: 80}
mission: {slots: 40, t_max_s: 420}
swarm: {leave_prob: 0.02, join_prob: 0.02, min_uavs: 3}
