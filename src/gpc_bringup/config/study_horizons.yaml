# Study: the output horizon N2 against the control horizon Nu (eq. 4), both modes, with a 10 kg
# payload on the 5 kg models and the plant's friction on; everything else as in config/paper.yaml
# (N2 = 20, Nu = 3 there). Run it with
#   gpc_experiment --offline --sweep src/gpc_bringup/config/study_horizons.yaml --out out/study_horizons
# 5 x 4 x 2 = 40 points of 10 s simulated each; figures of one run are in docs/sweeps/horizons/.
grid:
  mode: [nr, rls]
  /gpc/*:N2: [10, 15, 20, 40, 80]     # samples of 1 ms
  /gpc/*:Nu: [1, 2, 3, 5]
  puma_sim:payload_mass: [10.0]
  puma_sim:friction: [true]
maps:
  - [/gpc/*:Nu, /gpc/*:N2]
