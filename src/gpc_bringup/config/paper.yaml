# The paper's experiment: Durmus et al., "The Cost Function Minimization for Predictive Control by
# Newton-Raphson Method", IMECS 2008, Section V and Table II.
#
# A PUMA 560 carrying a 5 kg load at the flange moves from the initial to the desired angles of
# Table II; 10 s of simulated time in 10,000 steps of 1 ms. One decentralised GPC per joint, in
# N-R mode (Newton-Raphson with input-limit barriers, LU solve) or RLS mode (recursive least
# squares + the analytic law, eq. 10). `gpc_experiment` runs both modes from this one file; it
# only ever changes `mode`, the recorder's `output`, the simulator's start gate and (for short
# runs) `duration`, writing the derived file to <out>/<mode>/params.yaml.
#
# What the paper leaves unsaid and we chose (see README, "Choices the paper does not state"):
#   - the reference: a quintic (minimum-jerk) move over `move_time`, then hold until 10 s;
#   - horizons, lambda, barrier weight s, torque limits;
#   - the drive-train armature G^2 Jm is part of the plant (the real arm is geared; without it the
#     wrist is nearly massless and a per-joint SISO design is ill-posed (Armstrong, Khatib & Burdick 1986; Corke 1996));
#   - each joint's nominal CARIMA model (the N-R fixed model and the RLS prior) is a zero-order-hold
#     double integrator with the joint's inertia M_ii(q0) + armature at the initial pose, and
#     u_init is the gravity torque at q0 (bumpless start from a brake-held arm). Both are COMPUTED,
#     not typed: `gpc_nominal_models --write` fills the lines marked "generated" below from
#     src/puma_sim/config/puma560.yaml, and tests/test_nominal_models.py fails if they drift.

/**:
  ros__parameters:
    use_sim_time: true

puma_sim:
  ros__parameters:
    dt: 0.001                      # s, simulation and control period
    duration: 10.0                 # s of simulated time, then the simulator exits
    initial_positions: [0.0, -0.0872, 0.3490, -0.3490, -0.0872, 0.0]   # rad, Table II
    model_file: ""                 # "" = share/puma_sim/config/puma560.yaml
    payload_mass: 5.0              # kg at the flange
    armature: true                 # drive-train G^2 Jm on the mass-matrix diagonal
    friction: false                # the paper models none
    integrator: semi_implicit_euler
    stepping: lockstep             # deterministic whatever the machine load
    command_timeout: 2.0           # s (wall) before the hold-then-brake policy takes a silent joint
    republish_period: 0.5          # s (wall) before an unanswered state is sent again (late joiners)
    clock_every: 10                # /clock every 10 states (10 ms of sim time): each /clock costs every sim-time node a wake-up
                                   # (~0.1 ms CPU each on 2 cores); the recorder logs receive times by the wall clock
    measurement.enabled: false     # ideal sensors, as in the paper

trajectory_publisher:
  ros__parameters:
    profile: quintic               # minimum-jerk point to point
    joints: [joint1, joint2, joint3, joint4, joint5, joint6]
    start_positions: [0.0, -0.0872, 0.3490, -0.3490, -0.0872, 0.0]     # rad, Table II initial
    goal_positions: [0.1745, 0.0, 0.5235, -0.1745, 0.3490, 0.6981]     # rad, Table II desired
    start_time: 0.0                # s of simulated time
    move_time: 4.0                 # s; then hold at the goal until the end of the run

# The six controllers run as nodes /gpc/joint1 ... /gpc/joint6 (namespace gpc, one process each).
# Tuning they share:
/gpc/*:
  ros__parameters:
    mode: nr                       # nr | rls; gpc_experiment sets it per run
    dt: 0.001                      # s, must equal puma_sim.dt
    N1: 1
    N2: 20                         # 20 ms output horizon
    Nu: 3                          # control horizon
    lambda: [3.0e+3]               # weight on (delta u)^2, relative to each joint's B(1)^2 = (dt^2/J)^2 (lambda_relative)
    lambda_relative: true          # one lambda means the same loop on every joint; false: absolute, the paper's units
    terminal: lq                   # LQ cost-to-go beyond N2: the nominal loop is stable for every lambda and N2
    adapt: false                   # N-R keeps the physics model fixed (the paper's faster variant)
    model.delay: 0
    model.a: [-2.0, 1.0]           # A = (1 - q^-1)^2: a double integrator
    model.t: [-1.8, 0.81]          # observer T = (1 - 0.9 q^-1)^2 (Clarke et al. 1987 II): filters encoder steps; [0.0] = T = 1, the paper
    nr.s: 1.0e-12                  # barrier weight; J is ~1e-12 rad^2 here, so s biases the optimum by ~s
    nr.eps: 1.0e-7                 # relative-change stop of the paper
    nr.max_iter: 20
    rls.forgetting: 0.95           # mu, the paper's value
    rls.scaled_prior: true         # P(0) = diag(1, 1, b0^2, b0^2)/delta: the same relative uncertainty on a and b
    rls.delta: 1.0e-6              # P(0) = I / delta (times b0^2 on the b's, scaled_prior), the paper's value
    rls.dead_zone: 1.0e-12         # rad on the a-priori error of eq. (18); ideal sensors: adapt on almost every step
    rls.trace_max: 100.0           # safeguard: trace(P) <= 100 from the first update on; the default n/delta = 4e6 lets
                                   # coupling torques after a simulator reset burst the estimate (tests/test_fault_stack.py)

/gpc/joint1:
  ros__parameters:
    joint: joint1
    u_min: -97.6                     # generated: -robot.limits.effort_max_nm
    u_max: 97.6                      # generated
    model.b: [8.856344962668454e-08, 8.856344962668454e-08]  # generated
    u_init: -2.6645352591003757e-15  # generated

/gpc/joint2:
  ros__parameters:
    joint: joint2
    u_min: -186.4                    # generated
    u_max: 186.4                     # generated
    model.b: [6.728357999558413e-08, 6.728357999558413e-08]  # generated
    u_init: -65.3158509069775        # generated

/gpc/joint3:
  ros__parameters:
    joint: joint3
    u_min: -89.4                     # generated
    u_max: 89.4                      # generated
    model.b: [2.338367917701566e-07, 2.338367917701566e-07]  # generated
    u_init: -7.056651732752975       # generated

/gpc/joint4:
  ros__parameters:
    joint: joint4
    u_min: -24.2                     # generated
    u_max: 24.2                      # generated
    model.b: [2.5967084382876396e-06, 2.5967084382876396e-06]  # generated
    u_init: 0.021381554513465083     # generated

/gpc/joint5:
  ros__parameters:
    joint: joint5
    u_min: -20.1                     # generated
    u_max: 20.1                      # generated
    model.b: [2.6733942097275617e-06, 2.6733942097275617e-06]  # generated
    u_init: -0.4387617728441585      # generated

/gpc/joint6:
  ros__parameters:
    joint: joint6
    u_min: -21.3                     # generated
    u_max: 21.3                      # generated
    model.b: [2.5759254012003812e-06, 2.5759254012003812e-06]  # generated
    u_init: 0.0                      # generated

robot_state_publisher:
  ros__parameters:
    publish_frequency: 100.0        # /tf at 100 Hz of simulated time (every 10th 1 kHz state)
    robot_description: ""           # "" = share/puma_sim/urdf/puma560.urdf, generated from puma560.yaml

mcap_recorder:
  ros__parameters:
    use_sim_time: false            # log_time = wall receive time, as `ros2 bag record` without --use-sim-time; the
                                   # messages' own header stamps carry simulation time
    # topics: not set = every topic on the graph (an empty YAML list has no type in ROS 2)
    compression: zstd
