# Weakly observable rig (docs/physics.md, "Observability"): the spring acts
# at the camera's COM (tip = COM, no lever arm) with decoupled translational
# and rotational stiffness. A scale error is absorbed by the smooth base
# motion, so scale and gravity are nearly unobservable. SI units.
name: decoupled
units: "SI: kg, m, s, rad, N"
mass: 0.15                      # kg
inertia: [4.0e-4, 4.0e-4, 4.0e-4] # kg m^2, camera frame (as configs/rig.yaml)
gravity: 9.81                   # m/s^2
T_b_root:                       # spring root = the unloaded camera pose in the base frame (0.18 m above the handle)
  p: [0.0, 0.0, 0.18]
  R: [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]   # R_b_c at rest (camera looks along base +x)
T_c_tip:                        # tip at the COM, same axes as the camera
  p: [0.0, 0.0, 0.0]
  R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
spring:
  model: diagonal
  k_rot: [0.10, 0.10, 0.10]     # N m/rad about camera x, y, z (2.5 Hz with J = 4e-4)
  k_trans: [30.0, 100.0, 36.0]  # N/m along camera x, y (vertical when upright), z: the default coil's
                                #   shear and axial stiffness (2.2-4.1 Hz; sag m g / k = 1.47 cm upright)
cubic: 0.0
beta: 0.003                     # s
effects: {}
