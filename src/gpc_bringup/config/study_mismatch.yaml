# Study: a plant that differs from the models (config/paper.yaml's, computed for 5 kg with the robot
# file's drive-train armature): the armature scaled from 0.25x to 4x, with and without friction,
# both modes. Run it with
#   gpc_experiment --offline --sweep src/gpc_bringup/config/study_mismatch.yaml --out out/study_mismatch
# 5 x 2 x 2 = 20 points of 10 s simulated each; figures of one run are in docs/sweeps/mismatch/.
grid:
  mode: [nr, rls]
  puma_sim:armature_scale: [0.25, 0.5, 1.0, 2.0, 4.0]
  puma_sim:friction: [false, true]
maps:
  - [puma_sim:armature_scale, puma_sim:friction]
