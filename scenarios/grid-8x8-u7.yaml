# The paper's scenario scaled to 8 x 8 cells of 88 m (704 m square), 7 UAVs: a target case of
# the exact planner (`swarmplan bench exact`). Four strategic cells spread over the area, with
# the paper's demands (3, 2, 2) plus one more of 2; everything else is the paper's (Table I).
name: grid-8x8-u7
area: {width_m: 704, height_m: 704}
grid: {rows: 8, cols: 8}
strategic:
  - {cell: [1, 5], demand: 3}
  - {cell: [3, 1], demand: 2}
  - {cell: [6, 5], demand: 2}
  - {cell: [4, 6], demand: 2}
uav: {count: 7, max_count: 10}
mission: {slots: 24, t_max_s: 200}
