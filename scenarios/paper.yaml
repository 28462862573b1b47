# The paper's scenario (§V, Table I), written out; `swarmplan scenario show` prints the same.
name: paper
area: {width_m: 440, height_m: 440}
grid: {rows: 5, cols: 5}
strategic:
  - {cell: [1, 3], demand: 3}
  - {cell: [2, 0], demand: 2}
  - {cell: [4, 3], demand: 2}
channel: {environment: urban, carrier_hz: 2.0e9, bandwidth_hz: 1.0e6, noise_dbm: -170, noise_per_hz: true, min_snr_db: 10}
uav: {count: 4, max_count: 8, altitude_m: 100, speed_m_s: 10, p_oper_w: 300, p_comm_w: 5, max_tx_power_w: 0.2}
devices: {per_cell: 4, tx_power_w: 0.1, packet_bits: 1.0e6}
mission: {slots: 24, t_max_s: 200}
learning: {gamma: 0.85, learning_rate: 1.0e-4}
