# Study: the output horizon N2 against the control horizon Nu (eq. 4), both modes, everything else
# as in config/paper.yaml (N2 = 20, Nu = 3 there). Run it with
#   gpc_experiment --offline --sweep src/gpc_bringup/config/study_horizons.yaml --out out/study_horizons
# 4 x 4 x 2 = 32 points of 10 s simulated each; figures of one run are in docs/sweeps/horizons/.
grid:
  mode: [nr, rls]
  /gpc/*:N2: [5, 10, 20, 40]     # samples of 1 ms
  /gpc/*:Nu: [1, 2, 3, 5]
maps:
  - [/gpc/*:Nu, /gpc/*:N2]
