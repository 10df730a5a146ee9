# Noisy scenario: layer it over paper.yaml,
#   gpc_experiment --config src/gpc_bringup/config/paper.yaml --config src/gpc_bringup/config/noisy.yaml
# The encoders of a real PUMA resolve about 1e-4 rad per count at the joint; 62832 counts per
# revolution is 2*pi / 1e-4. On top of it a little Gaussian noise, deterministic under the seed.
# Target: the TRUE final error within 1-2 counts (1-2e-4 rad), with no limit cycle worse.
puma_sim:
  ros__parameters:
    measurement.enabled: true
    measurement.counts_per_rev: [62832.0, 62832.0, 62832.0, 62832.0, 62832.0, 62832.0]
    measurement.position_noise: 2.0e-5       # rad, 1 sigma (a fifth of a count)
    measurement.velocity_noise: 1.0e-3       # rad/s, 1 sigma
    measurement.delay_steps: 0
    measurement.seed: 1

# The RLS dead zone must exceed what the sensor alone can produce in the a-priori error of eq. (18),
# or quantisation steps drive the estimator (mu = 0.95 remembers ~20 samples) into bursting. With
# 1e-4 rad counts that bound is ~1e-3 rad on the T-filtered increments; in this scenario the
# estimator therefore updates only on large prediction errors (in practice: almost never).
/gpc/*:
  ros__parameters:
    rls.dead_zone: 1.0e-3
