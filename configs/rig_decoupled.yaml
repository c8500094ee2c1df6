# Weakly observable rig (DESIGN.md section 4, observability): the spring acts
# at the camera's COM (tip = COM, no lever arm) with decoupled translational
# and rotational stiffness. A scale error is absorbed by the smooth base
# motion, so scale and gravity are nearly unobservable. SI units.
name: decoupled
units: "SI: kg, m, s, rad, N"
mass: 0.15                      # kg
inertia: [2.5e-4, 2.5e-4, 2.5e-4] # kg m^2, camera frame
gravity: 9.81                   # m/s^2
T_b_root:                       # spring root = the unloaded camera pose in the base frame (0.18 m above the handle)
  p: [0.0, 0.0, 0.18]
  R: [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]   # R_b_c at rest (camera looks along base +x)
T_c_tip:                        # tip at the COM, same axes as the camera
  p: [0.0, 0.0, 0.0]
  R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
spring:
  model: diagonal
  k_rot: [0.10, 0.10, 0.08]     # N m/rad about camera x, y, z
  k_trans: [60.0, 60.0, 60.0]   # N/m along camera x, y, z (sag m g / k = 2.45 cm)
cubic: 0.0
beta: 0.003                     # s
effects: {}
