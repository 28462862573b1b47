# The paper's scenario scaled to 10 x 10 cells of 88 m (880 m square), 10 UAVs: a target case
# of the exact planner (`swarmplan bench exact`). Five strategic cells spread over the area,
# demands 3, 2, 2, 2, 3; everything else is the paper's (Table I).
name: grid-10x10-u10
area: {width_m: 880, height_m: 880}
grid: {rows: 10, cols: 10}
strategic:
  - {cell: [1, 7], demand: 3}
  - {cell: [3, 2], demand: 2}
  - {cell: [5, 8], demand: 2}
  - {cell: [7, 4], demand: 2}
  - {cell: [2, 4], demand: 3}
uav: {count: 10, max_count: 12}
mission: {slots: 24, t_max_s: 200}
