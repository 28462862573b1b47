# The paper's swarm change inside one frame: 4 UAVs, a 5th joins at slot 6, two leave at slot 14.
name: paper-4-5-3
swarm:
  schedule:
    - {slot: 6, join: 1}
    - {slot: 14, leave: 2}
