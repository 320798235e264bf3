version: 1
name: open-sanity
world: [60.0, 60.0]
obstacles: []
start:
  center: [18.0, 18.0]
  radius: 3.0
goal:
  center: [42.0, 42.0]
  radius: 5.0
max_steps: 4000
