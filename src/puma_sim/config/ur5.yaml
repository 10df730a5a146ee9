# Universal Robots UR5: a second 6R arm for the stack, in the layout of puma560.yaml (parsed by
# puma_sim.robot.load_robot; SI units, radians). urdf/ur5.urdf is generated from it by puma_urdf.
# Sources:
#   - kinematics: Universal Robots' standard DH table of the UR5 ("DH parameters for calculations of
#     kinematics and dynamics", Universal Robots support article): d1 = 0.089159, a2 = -0.425,
#     a3 = -0.39225, d4 = 0.10915, d5 = 0.09465, d6 = 0.0823, alpha = [pi/2, 0, 0, pi/2, -pi/2, 0];
#   - inertials: the UR5 model of K. M. Lynch and F. C. Park, "Modern Robotics: Mechanics, Planning, and
#     Control", Cambridge University Press, 2017, and its software (Mlist, Glist, Slist: masses
#     3.7, 8.393, 2.275, 1.219, 1.219, 0.1879 kg and principal inertias in centre-of-mass frames),
#     re-expressed here in the DH frames. Its space frame is DH frame 0 turned by pi about z; its joint
#     axes and zero pose coincide with the DH table's (checked by tests/test_urdf_second_arm.py);
#   - limits: UR5 technical specifications (Universal Robots): +-360 deg on every joint, 180 deg/s, and
#     150 N m (base, shoulder, elbow) and 28 N m (wrists) joint torque;
#   - payload: the UR5's rated 5 kg; no drive-train data are published, so there is no armature.
robot:
  name: ur5
  joints: [joint1, joint2, joint3, joint4, joint5, joint6]
  dh_convention: standard
  dh:
    - {alpha_rad: 1.5707963267948966,  a_m: 0.0,      d_m: 0.089159, theta_offset_rad: 0.0}
    - {alpha_rad: 0.0,                 a_m: -0.425,   d_m: 0.0,      theta_offset_rad: 0.0}
    - {alpha_rad: 0.0,                 a_m: -0.39225, d_m: 0.0,      theta_offset_rad: 0.0}
    - {alpha_rad: 1.5707963267948966,  a_m: 0.0,      d_m: 0.10915,  theta_offset_rad: 0.0}
    - {alpha_rad: -1.5707963267948966, a_m: 0.0,      d_m: 0.09465,  theta_offset_rad: 0.0}
    - {alpha_rad: 0.0,                 a_m: 0.0,      d_m: 0.0823,   theta_offset_rad: 0.0}
  links:                       # in DH frame i; inertia about the COM, frame-i axes: [ixx, iyy, izz, ixy, ixz, iyz]
    - {mass_kg: 3.7,    com_m: [0.0, 0.0, 0.0],          inertia_kgm2: [0.010267495893, 0.00666, 0.010267495893, 0.0, 0.0, 0.0]}
    - {mass_kg: 8.393,  com_m: [0.145, 0.0, 0.13585],    inertia_kgm2: [0.0151074, 0.22689067591, 0.22689067591, 0.0, 0.0, 0.0]}
    - {mass_kg: 2.275,  com_m: [0.14225, 0.0, 0.01615],  inertia_kgm2: [0.004095, 0.049443313556, 0.049443313556, 0.0, 0.0, 0.0]}
    - {mass_kg: 1.219,  com_m: [0.0, -0.093, 0.0],       inertia_kgm2: [0.111172755531, 0.111172755531, 0.21942, 0.0, 0.0, 0.0]}
    - {mass_kg: 1.219,  com_m: [0.0, 0.09465, 0.0],      inertia_kgm2: [0.111172755531, 0.21942, 0.111172755531, 0.0, 0.0, 0.0]}
    - {mass_kg: 0.1879, com_m: [0.0, 0.0, -0.0823],      inertia_kgm2: [0.0171364731454, 0.033822, 0.0171364731454, 0.0, 0.0, 0.0]}
  gravity_m_s2: 9.81
  payload: {mass_kg: 5.0, com_m: [0.0, 0.0, 0.0]}
  limits:
    position_min_rad: [-6.283185307179586, -6.283185307179586, -6.283185307179586, -6.283185307179586, -6.283185307179586, -6.283185307179586]
    position_max_rad: [6.283185307179586, 6.283185307179586, 6.283185307179586, 6.283185307179586, 6.283185307179586, 6.283185307179586]
    velocity_max_rad_s: [3.141592653589793, 3.141592653589793, 3.141592653589793, 3.141592653589793, 3.141592653589793, 3.141592653589793]
    effort_max_nm: [150.0, 150.0, 150.0, 28.0, 28.0, 28.0]
