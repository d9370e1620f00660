# Sensor noise at three levels (half, the configs' 2 cm / 1 cm, double) of the position (UWB/USBL)
# and depth sensors together, on 10 seeds of every scenario; one summary.csv group per level.
name: noise
scenarios: [pool, lake, sea]
seeds: {first: 1, count: 10}
cases:
  - [sensors.position_sigma_m=0.01, sensors.depth_sigma_m=0.005]
  - [sensors.position_sigma_m=0.02, sensors.depth_sigma_m=0.01]
  - [sensors.position_sigma_m=0.04, sensors.depth_sigma_m=0.02]
timeout_s: 1800
