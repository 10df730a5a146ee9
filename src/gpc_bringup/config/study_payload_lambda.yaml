# Study: how far the shipped tuning (config/paper.yaml, models computed for 5 kg) carries a payload
# from 0 to 10 kg, for a move weight lambda over four decades around the file's relative 3e3
# (lambda_relative: lambda is multiplied by each joint's B(1)^2), with the plant's friction on.
# Both modes side by side. Run it with
#   gpc_experiment --offline --sweep src/gpc_bringup/config/study_payload_lambda.yaml --out out/study_payload_lambda
# 5 x 5 x 2 = 50 points of 10 s simulated each; figures of one run are in docs/sweeps/payload_lambda/.
grid:
  mode: [nr, rls]
  puma_sim:payload_mass: [0.0, 2.5, 5.0, 7.5, 10.0]      # kg at the flange
  /gpc/*:lambda: [3.0e+1, 3.0e+2, 3.0e+3, 3.0e+4, 3.0e+5]   # relative weight on (delta u)^2: 0.01x .. 100x
  puma_sim:friction: [true]
maps:
  - [puma_sim:payload_mass, /gpc/*:lambda]
