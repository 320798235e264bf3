version: 1
name: own-funnel
world: [50.0, 50.0]
obstacles:
- polygon:
  - [0.0, 20.0]
  - [21.5, 27.0]
  - [21.5, 28.5]
  - [0.0, 21.5]
- polygon:
  - [50.0, 20.0]
  - [50.0, 21.5]
  - [28.5, 28.5]
  - [28.5, 27.0]
- polygon:
  - [12.0, 37.0]
  - [38.0, 37.0]
  - [38.0, 38.5]
  - [12.0, 38.5]
start:
  center: [10.0, 8.0]
  radius: 3.0
goal:
  center: [25.0, 45.0]
  radius: 5.0
max_steps: 6000
