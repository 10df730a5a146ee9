# PUMA 560 robot data: the ONE place for the arm's numbers (kinematics, inertials, limits, drive train).
# Parsed by puma_sim.robot.load_robot (which validates every key) and by other packages; SI units, radians.
# Sources:
#   - kinematics: Table I of Durmus et al., IMECS 2008, standard DH, Fu-Gonzalez-Lee frames;
#   - inertials: Armstrong-Khatib-Burdick (1986) as compiled by Corke & Armstrong-Helouvry (1994), re-expressed
#     in that paper's link frames;
#   - drive train: Corke's Robotics Toolbox (RTB) Puma560 model, referred to the joint side;
#   - torque limits: Armstrong, Khatib & Burdick (ICRA 1986, Table 7).
robot:
  name: puma560
  joints: [joint1, joint2, joint3, joint4, joint5, joint6]
  dh_convention: standard      # link transform Rz(theta+theta_offset) Tz(d) Tx(a) Rx(alpha); joint i turns about z_(i-1)
  dh:                          # one entry per joint, Table I of Durmus et al. 2008
    - {alpha_rad: -1.5707963267948966, a_m: 0.0,     d_m: 0.0,    theta_offset_rad: 0.0}
    - {alpha_rad: 0.0,                 a_m: 0.4318,  d_m: 0.1491, theta_offset_rad: 0.0}
    - {alpha_rad: 1.5707963267948966,  a_m: -0.0203, d_m: 0.0,    theta_offset_rad: 0.0}
    - {alpha_rad: -1.5707963267948966, a_m: 0.0,     d_m: 0.4331, theta_offset_rad: 0.0}
    - {alpha_rad: 1.5707963267948966,  a_m: 0.0,     d_m: 0.0,    theta_offset_rad: 0.0}
    - {alpha_rad: 0.0,                 a_m: 0.0,     d_m: 0.056,  theta_offset_rad: 0.0}
  links:                       # per link, in frame i; inertia about the COM, frame-i axes: [ixx, iyy, izz, ixy, ixz, iyz]
    # Link 1's mass is unknown in the literature (0); its 0.35 is the inertia about the joint-1 axis (y1 here).
    - {mass_kg: 0.0,  com_m: [0.0, 0.0, 0.0],         inertia_kgm2: [0.0, 0.35, 0.0, 0.0, 0.0, 0.0]}
    - {mass_kg: 17.4, com_m: [-0.3638, 0.006, 0.07745], inertia_kgm2: [0.13, 0.524, 0.539, 0.0, 0.0, 0.0]}
    - {mass_kg: 4.8,  com_m: [0.0203, 0.0141, 0.070],  inertia_kgm2: [0.066, 0.086, 0.0125, 0.0, 0.0, 0.0]}
    - {mass_kg: 0.82, com_m: [0.0, -0.019, 0.0],       inertia_kgm2: [1.8e-3, 1.3e-3, 1.8e-3, 0.0, 0.0, 0.0]}
    - {mass_kg: 0.34, com_m: [0.0, 0.0, 0.0],          inertia_kgm2: [0.3e-3, 0.4e-3, 0.3e-3, 0.0, 0.0, 0.0]}
    # Frame 6 is at the flange, d6 = 0.056 beyond the wrist centre, hence the COM at z = -0.024.
    - {mass_kg: 0.09, com_m: [0.0, 0.0, -0.024],       inertia_kgm2: [0.15e-3, 0.15e-3, 0.04e-3, 0.0, 0.0, 0.0]}
  gravity_m_s2: 9.8062         # along -z of the base frame
  payload: {mass_kg: 5.0, com_m: [0.0, 0.0, 0.0]}   # point mass at the flange (origin of frame 6), Section V of Durmus et al. 2008
  limits:
    # RTB Puma560 qlim (deg, RTB frames; RTB cites Wang & Chen, IEEE T-RA 7(4) 1991):
    #   [-160,160], [-45,225], [-225,45], [-110,170], [-100,100], [-266,266].
    # Mapped to the paper's frames with q_paper = q_rtb - [pi, pi, pi, 0, 0, 0]:
    #   joint 2: [-225, 45] deg; joint 3: [-405, -135] deg, wrapped by +360 to [-45, 225] deg; joints 4-6 unchanged.
    #   joint 1: the literal map gives [-340, -20] deg (== [20, 340]), which excludes the paper's Table II angles
    #   (0 and 10 deg). Joint 1 turns about the vertical base axis, so its zero is set by the base frame's yaw,
    #   a mounting convention; we keep RTB's 320 deg span centred on the paper's zero: [-160, 160] deg.
    # Every Table II initial and desired angle lies inside these (checked by tests/test_puma_sim_core.py).
    position_min_rad: [-2.792526803190927, -3.9269908169872414, -0.7853981633974483, -1.9198621771937625, -1.7453292519943295, -4.642575810304916]
    position_max_rad: [2.792526803190927, 0.7853981633974483, 3.9269908169872414, 2.9670597283903604, 1.7453292519943295, 4.642575810304916]
    # Not given by the sources above: an engineering bound (about 115 deg/s for the arm, 230 deg/s for the
    # wrist), far above the paper's move (< 0.7 rad in 10 s). Beyond these or the position limits the simulator's
    # safety layer (puma_sim.safety) brakes the whole arm and marks the run invalid.
    velocity_max_rad_s: [2.0, 2.0, 2.0, 4.0, 4.0, 4.0]
    effort_max_nm: [97.6, 186.4, 89.4, 24.2, 20.1, 21.3]   # Armstrong, Khatib & Burdick 1986, Table 7
  drive:                       # joint-side drive-train terms (RTB convention), optional in the sim
    armature_kgm2: [0.784030, 2.324815, 0.576873, 0.190791, 0.170706, 0.194065]    # G^2 Jm
    viscous_nm_s_rad: [5.80182, 9.49687, 3.98043, 0.41165, 0.42728, 0.21582]       # G^2 B
    coulomb_pos_nm: [24.7314, 13.5847, 7.0892, 0.8516, 0.6660, 0.3037]             # |G| Tc+ (qd > 0)
    coulomb_neg_nm: [-27.2358, -7.6549, -5.6392, -1.2850, -1.0429, -0.8052]        # |G| Tc- (qd < 0)
