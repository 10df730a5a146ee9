# Real time with every node as its own process: the paper's experiment at 50 Hz. Layer it over paper.yaml,
#   gpc_experiment --realtime --config src/gpc_bringup/config/paper.yaml --config src/gpc_bringup/config/realtime_processes.yaml
# (the offline engine takes the same two files: gpc_experiment --offline --config ... --config ...).
# On the 2-core machine the nine processes cannot answer a state within 1 ms, nor within 10 ms
# (docs/performance.md, "Real time with every node as a process"); 50 Hz is the lowest rate at which
# this tuning still tracks (at 25 Hz the offline final error is 0.18 rad).
# What scales with the period dt (bench/bench_realtime.py, scenario_values, generates this file):
#   - lambda keeps its ratio to G^T G: b, hence G, scales as dt^2, so lambda as dt^4; N1, N2, Nu
#     stay in samples (N2 = 20: 0.4 s). A 20 ms horizon (N2 = 5 at 250 Hz) does not stabilise;
#   - the observer T keeps its time constant (9.5 ms): the pole 0.9 per 1 ms is 0.9^20 per 20 ms;
#   - /clock, /flange_pose and the command-timeout hold keep their sim-time periods (>= one step).
# The models (lines marked "generated") are computed for this dt from the layered parameters:
#   gpc_nominal_models --config src/gpc_bringup/config/paper.yaml --config src/gpc_bringup/config/realtime_processes.yaml --write
# (b = dt^2 / 2 M_ii(q0), 400 times paper.yaml's; u_init, u_min, u_max do not depend on dt and come from paper.yaml).
puma_sim:
  ros__parameters:
    dt: 0.02
    clock_every: 1
    flange_pose_every: 1
    hold_steps: 1
/gpc/*:
  ros__parameters:
    dt: 0.02
    lambda: [0.0016]
    lambda_relative: false         # this file's weight is absolute (rad^2/(N m)^2), tuned for 50 Hz
    model.t: [-0.24315330918114442, 0.014780882941434571]
/gpc/joint1:
  ros__parameters:
    model.b: [3.542537985067382e-05, 3.542537985067382e-05]  # generated
/gpc/joint2:
  ros__parameters:
    model.b: [2.6913431998233655e-05, 2.6913431998233655e-05]  # generated
/gpc/joint3:
  ros__parameters:
    model.b: [9.353471670806264e-05, 9.353471670806264e-05]  # generated
/gpc/joint4:
  ros__parameters:
    model.b: [0.0010386833753150558, 0.0010386833753150558]  # generated
/gpc/joint5:
  ros__parameters:
    model.b: [0.0010693576838910247, 0.0010693576838910247]  # generated
/gpc/joint6:
  ros__parameters:
    model.b: [0.0010303701604801525, 0.0010303701604801525]  # generated
