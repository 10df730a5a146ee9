# Payload sweep: the unchanged paper.yaml (models computed for 5 kg) must stay stable and accurate
# for any payload from 0 to 10 kg. Run it with
#   gpc_experiment --offline --sweep src/gpc_bringup/config/payload_sweep.yaml
# Target: final angle errors <= 1e-5 rad at every point, in both modes.
duration: 10.0
grid:
  mode: [nr, rls]
  puma_sim:payload_mass: [0.0, 2.5, 5.0, 7.5, 10.0]
