# Zebedee-like handheld rig: a camera head (0.15 kg) on top of a soft coil
# spring in bending, spring root clamped in the handle. SI units throughout
# (kg, m, s, rad, N). Frames: base b (x forward, y left, z up when upright),
# camera c = the camera's centre of mass with OpenCV optical axes
# (x right, y down, z forward); see springgraph/rig.py.
# Linear modes upright (rig_modes): swing 1.51-1.52 Hz, torsion 2.5 Hz, axial 4.1 Hz,
# lateral-tilt 8.9-9.2 Hz (the tip shuttling under the COM: sqrt((k_th + k r^2)/J),
# cannot come below ~6 Hz with a 0.10 m lever arm and a camera-sized J unless the
# shear stiffness is ~10 N/m, which lets the head swing ~20 cm). Sag 1.47 cm.
name: zebedee_coil
units: "SI: kg, m, s, rad, N"
mass: 0.15                      # kg
inertia: [4.0e-4, 4.0e-4, 4.0e-4] # kg m^2, diagonal about the COM, camera frame (camera + mount plate,
                                #   radius of gyration 5.2 cm; isotropic: pose-only spring model exact)
gravity: 9.81                   # m/s^2
T_b_root:                       # spring reference = unloaded tip, in the base frame (top of an 8 cm coil
  p: [0.0, 0.0, 0.08]           #   whose root is clamped in the handle top); spring axis = base +z
  R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
T_c_tip:                        # spring tip in the camera frame: 0.10 m below the COM (camera +y is down);
  p: [0.0, 0.10, 0.0]           # tip axes = root axes at rest, i.e. R_c_tip = R_b_c^T
  R: [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
spring:                         # coil spring in bending (K6 derived, see rig.coil_stiffness); e0 = 0
  model: coil
  shear: [30.0, 36.0]           # N/m, lateral tip stiffness along tip x, y (tilt held; 1.2x on y)
  bending: [0.70, 0.84]         # N m/rad, tilt stiffness about tip x, y (position held; 1.2x on y)
  coupling: 0.2                 # translation-tilt coupling, fraction of sqrt(k_th k), cantilever sign
  axial: 100.0                  # N/m (sag m g / k = 1.47 cm upright)
  torsion: 0.10                 # N m/rad
cubic: 0.0                      # 1/rad^2, rotational hardening (stiffness x (1 + cubic e^2))
beta: 0.002                     # s, damping C6 = beta K6: zeta 1.3-1.4% swing, 1.6% torsion, 2.6% axial,
                                #   5.5-5.7% lateral-tilt (stiffness-proportional: grows with frequency)
effects: {}                     # switched-on effects (simulator.EFFECTS), name: parameter
